"""The study's real set-up on one PC: a Geomagic Touch through OpenHaptics drives the HEBI A-2085-06 arm.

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

The two stations are those of ``teleop master --device touch`` and ``teleop slave --backend hebi``, in
one paced loop over a loopback link. Run: ``python examples/touch_to_hebi.py [cell.json]`` (Ctrl-C to
stop: the arm brakes to rest under gravity compensation before its modules are released).
"""

import sys
import time

import numpy as np

from wbc import MasterStation, TouchDevice, UdpLink, build_slave, load_arm_config, load_robot, stop_on_signals

cell = load_arm_config(sys.argv[1] if len(sys.argv) > 1 else None)
slave_end = UdpLink.slave_end()
master_end = UdpLink.master_end(slave_end.address)
t = np.zeros(1)  # seconds since the loop began: the clock the recording keeps
# The arm the config names (a clear error names what was looked for if absent), refused if it stands
# inside the cell; HEBI closes its own position/velocity loops, so the controller sends q, q̇ and the
# feed-forward effort.
slave = build_slave(cell, slave_end, t, robot=load_robot("a2085"))
with stop_on_signals() as stop, slave:  # leaving it parks the arm before its modules are released
    touch = TouchDevice()  # a clear error names libHD.so or the HD error if the Touch is absent
    master = MasterStation.from_settings(touch, master_end, cell.settings)
    start = time.monotonic()

    def operator(k: int, now: float) -> None:
        t[0] = now - start
        master.tick(now)  # the stylus read, its sample sent, the slave's force rendered

    try:
        loop = slave.run(stop=stop, start=start, before=operator)
    finally:
        touch.close()
        master_end.close()
controller = slave.controller
print(
    f"{controller.counters.cycles} cycles, deadline misses {loop.misses}, "
    f"tool at {np.round(controller.output.tool_position, 3)} m"
)
