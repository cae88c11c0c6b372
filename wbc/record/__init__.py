"""What a run leaves behind: the per-cycle recorder, the MCAP log, the metrics, the clearance check
and the plots. May import ``robots`` and ``tasks``; the runtime feeds it, it never drives a loop."""
