import os

# Keep tests reproducible and single-threaded enough for the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")

# No reruns. Real processes on this shared VM: it loses its CPU for 40-150 ms at a time
# (docs/RELIABILITY.md). A test whose real-time step such a stall can spoil retries that step itself,
# once, and only on measured evidence of the stall (harness/e2e_helpers.retry_on_stall: the
# streamer's cycle lateness, a gap in the arm's state stream by the arm's own clock t_mono); never after
# an arm_fault, never nested. Everything else fails the first time.
