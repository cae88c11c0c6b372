"""The simulated teleoperation session assembled by hand from the library's pieces.

A scripted operator holds a simulated Touch; its samples go over real loopback UDP to the
controller, which drives the MuJoCo twin of the A-2085-06; the contact force comes back over UDP and
the Touch renders it. This is what `teleop sim` does, minus recording and pacing, so you can see how
to build your own loop. Run: ``python examples/teleop_sim.py``.
"""

import numpy as np

from wbc import (
    MasterStation,
    MujocoWorld,
    SimulatedTouch,
    SlaveStation,
    Table,
    TeleopController,
    UdpLink,
    controller_settings,
    load_robot,
    load_scenario,
    table_obstacle,
)

scenario = load_scenario(None)  # the packaged default: reach, trace, press, re-clutch
robot = load_robot("a2085")
settings = controller_settings(scenario)

# The slave: the MuJoCo arm on its table, and the controller that avoids the table and keep-out obstacles.
world = MujocoWorld(scenario.obstacles, control_dt=settings.dt, table=Table())
world.reset(np.array(scenario.robot.q0))
controller = TeleopController(robot, settings, (*scenario.obstacles, table_obstacle(Table())))

# The link: two UDP sockets on loopback; the ends open a session (a handshake inside their polls), and
# the slave then answers the master of its session only.
slave_end = UdpLink.slave_end()
master_end = UdpLink.master_end(slave_end.address)

touch = SimulatedTouch(scenario.master.waypoints)
master = MasterStation(touch, master_end, settings.dt, passivity=settings.force.passivity, advance=touch.step)
slave = SlaveStation(controller, world, slave_end, advance=world.step)

peak_force = 0.0
for k in range(int(scenario.duration / settings.dt)):
    now = k * settings.dt  # unpaced: a real loop would wait for the next millisecond here
    master.tick(now)
    slave.tick(now)
    peak_force = max(peak_force, float(np.linalg.norm(world.contact_force())))

tool = controller.output.tool_position
print(f"{controller.counters.cycles} cycles, {controller.retargeter.counters.engagements} engagements")
print(f"tool at {np.round(tool, 3)} m, peak contact force {peak_force:.1f} N")
print(f"packets: {slave_end.counters.accepted} accepted, {slave_end.counters.rejected_total} rejected")
master_end.close()
slave_end.close()
