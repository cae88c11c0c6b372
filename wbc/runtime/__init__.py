"""The running system: the master and slave stations, the master's own process, pacing, the
simulated session (:func:`wbc.runtime.session.run_sim`) and the remote halves (``teleop master`` /
``teleop slave``). It may import every other room of ``wbc`` but the benchmarks, and ``sim``."""
