"""What a run leaves behind: the per-cycle recorder (streamed to disk), the MCAP log, the metrics, the
clearance check, the plots, LeRobot datasets, and the one writer of a run's outputs. May import
``robots``, ``tasks`` and ``sim`` (the cameras that render a dataset's pictures); the runtime feeds it,
it never drives a loop."""
