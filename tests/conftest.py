import os

# Keep tests reproducible and single-threaded enough for the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")
