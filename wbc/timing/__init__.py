"""Keeping time: the one loop driver (:func:`wbc.timing.loop.run_loop`, three schedules), pacing a
loop at its rate and counting its deadline misses (:class:`wbc.timing.pacing.RateKeeper`), ending a
run on SIGINT/SIGTERM as a flag polled each cycle, and the hypervisor's steal time. Imports nothing
of the package: the runtime, the benchmarks and the recorder build on it."""
