"""The simulated teleoperation session from the library's pieces, in a loop of your own.

A scripted operator holds a simulated Touch; its master station sends the samples over real loopback
UDP to the slave — the controller driving the MuJoCo twin of the A-2085-06, assembled from the
scenario by ``build_slave`` as ``teleop sim`` assembles it — and renders the force that comes back.
This is what `teleop sim --fast` does, minus its metrics and plots, so you can see how to build your
own loop around the two stations. Run: ``python examples/teleop_sim.py``.
"""

import numpy as np

from wbc import (
    MasterStation,
    SimulatedTouch,
    UdpLink,
    build_slave,
    controller_settings,
    load_robot,
    load_scenario,
)

scenario = load_scenario(None)  # the packaged default: reach, trace, press, re-clutch
settings = controller_settings(scenario)

# The link: two UDP sockets on loopback; the ends open a session (a handshake inside their polls), and
# the slave then answers the master of its session only. Both stamp and age packets on the loop's own
# clock ``t``, the simulated time, as every part of an unpaced run must.
t = np.zeros(1)
slave_end = UdpLink.slave_end(clock=lambda: float(t[0]))
master_end = UdpLink.master_end(slave_end.address, clock=lambda: float(t[0]))

# The master: the operator's simulated Touch and its station, as the settings tree has it (passivity,
# damping, the rendered surface).
touch = SimulatedTouch(scenario.master.waypoints)
master = MasterStation.from_settings(touch, master_end, settings, advance=touch.step)

# The slave: the scenario's MuJoCo arm on its table, the controller that avoids the table and the
# obstacles it is told of, and the recording of every cycle; ``t`` is the clock the recording keeps.
slave = build_slave(scenario, slave_end, t, robot=load_robot("a2085"), paced=False)


def operator(k: int, now: float) -> None:
    """Each cycle, before the slave's: the simulated time, and the master's own cycle."""
    t[0] = now  # unpaced: cycle k at k·dt, as fast as the machine allows
    master.tick(now)


with slave:  # leaving it closes the arm, the link and the recording (and would park a real arm)
    slave.run(cycles=int(round(scenario.duration / settings.dt)), before=operator)
master_end.close()

controller, signals = slave.controller, slave.signals()
peak_force = float(np.linalg.norm(signals["contact_force"], axis=1).max())
print(f"{controller.counters.cycles} cycles, {controller.retargeter.counters.engagements} engagements")
print(f"tool at {np.round(controller.output.tool_position, 3)} m, peak contact force {peak_force:.1f} N")
print(f"packets: {slave_end.counters.accepted} accepted, {slave_end.counters.rejected_total} rejected")
