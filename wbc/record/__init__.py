"""What a run leaves behind: the per-cycle recorder (streamed to disk), the MCAP log, the metrics, the
clearance check, the plots and LeRobot datasets. May import ``robots`` and ``tasks``; the runtime
feeds it (and hands a dataset its cameras), it never drives a loop."""
