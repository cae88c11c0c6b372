"""One control cycle of the slave: the controller, its settings, the reference smoother, the torque
layer, contact estimation and the watchdog. May import ``wbc.ik``, ``retarget``, ``tasks`` and
``robots``; never the link, the runtime or the recording."""
