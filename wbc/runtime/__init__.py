"""The running system: the master and slave stations, the master's own process, the arm's config
file, parking and replay on a real arm, the simulated session (:func:`wbc.runtime.session.run_sim`)
and the remote halves (``teleop master`` / ``teleop slave``). It keeps time with ``wbc.timing`` and
may import every other room of ``wbc`` but the benchmarks, and ``sim``."""
