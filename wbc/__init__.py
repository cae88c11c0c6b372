"""The teleoperation controller and the application around it, one room per concern.

- ``wbc.ik``: the differential-IK QP, its compiled kernel and the Python classes around it.
  May import ``tasks``, ``robots``.
- ``wbc.control``: the one-cycle controller, its settings, reference smoothing, the torque layer,
  contact estimation, the watchdog. May import ``wbc.ik``, ``retarget``, ``tasks``, ``robots``.
- ``wbc.link``: the master ↔ slave packets, their codec kernel, sessions, the UDP and Zenoh transports.
  May import ``robots``.
- ``wbc.record``: recording a run, its MCAP log, metrics, clearances, plots. May import ``robots``,
  ``tasks``.
- ``wbc.runtime``: the stations, the master process, pacing, the simulated session, the remote
  halves. May import every room above, and ``sim``.
- ``wbc.bench``: benchmarks, machine floors, the model report. May import anything; nothing imports it.

``wbc.cli`` is the ``teleop`` command. Below ``wbc`` lie ``tasks``, ``retarget`` and ``sim``, and below
them ``robots``; nothing imports upward.
"""
