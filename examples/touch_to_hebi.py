"""The study's real set-up: a Geomagic Touch through OpenHaptics drives the HEBI A-2085-06 arm.

Start-up checklist (do it every time):
1. Touch: run Touch Setup / Touch Diagnostic once; put the stylus in the inkwell so OpenHaptics
   calibrates (the driver renders no force until calibration reports OK). libHD.so must be on the
   library path, or give it in $WBC_LIBHD.
2. Arm: power the six modules, check in HEBI Scope that family "Arm" shows J1_base ... J6_wrist3, and
   that their zero offsets are right (a wrong zero looks like reversed gravity compensation).
3. Cell: the arm's config (robots/data/a2085_arm.json, or your own file as the first argument: HEBI
   names, gains, workspace box, obstacles, controller settings; see wbc/runtime/arm_config.py). The
   kit's gains (robots/data/A-2085-06_gains.xml) are loaded before streaming.
4. E-stop within reach. Clear the workspace. Start with the arm at rest near its home pose.
5. Clutch: hold stylus button 1 to move the arm (the target starts exactly where the arm is, and only
   the stylus's motion since then moves it); release to stop and reposition the stylus. Button 2
   toggles force feedback. If the Touch goes silent for 50 ms the arm brakes and holds, and moves again
   only after you release and press the clutch.

Run: ``python examples/touch_to_hebi.py [cell.json]`` (Ctrl-C to stop: the arm brakes to rest under
gravity compensation before its modules are released).
"""

import sys
import time

import numpy as np

from wbc import (
    HebiBackend,
    PassivityController,
    RateKeeper,
    TeleopController,
    TouchDevice,
    load_arm_config,
    load_robot,
    park,
)

cell = load_arm_config(sys.argv[1] if len(sys.argv) > 1 else None)
settings = cell.settings
robot = load_robot("a2085")
arm = HebiBackend.connect(**cell.connect_options())  # a clear error names what was looked for if absent
touch = TouchDevice()  # a clear error names libHD.so or the HD error if the Touch is absent
# HEBI closes its own position/velocity loops: the controller sends q, q̇ and the feed-forward effort.
controller = TeleopController(robot, settings, cell.obstacles, position_command=True)
controller.reset(arm.read())
passivity = PassivityController(settings.dt, enabled=settings.force.passivity)
pacer = RateKeeper(settings.dt)
try:
    while True:
        now = time.monotonic()
        sample = touch.read()  # None once the servo loop has stopped: the watchdog then holds the arm
        out = controller.step(sample, arm.read(), now)
        arm.write(out.command)
        if sample is not None:
            touch.write_force(passivity.update(out.master_force, sample.velocity))
        pacer.wait()
except KeyboardInterrupt:
    pass
finally:
    touch.close()
    park(controller, arm, "example stopping")  # never release an arm that may still move
    arm.close()
    print(
        f"{controller.counters.cycles} cycles, deadline misses {pacer.misses}, "
        f"tool at {np.round(controller.output.tool_position, 3)} m"
    )
