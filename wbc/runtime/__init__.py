"""The running system: the slave station and its one assembly (:func:`wbc.runtime.slave_station.
build_slave`), the master's station and its own process, the arm's config file, parking and replay on
a real arm, the simulated session (:func:`wbc.runtime.session.run_sim`) and the remote halves
(``teleop master`` / ``teleop slave``). It keeps time with ``wbc.timing`` and may import every other
room of ``wbc`` but the benchmarks, and ``sim``."""
