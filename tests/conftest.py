import os

# Keep tests reproducible and single-threaded enough for the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

# Real processes on this shared VM: it loses its CPU for 40-150 ms at a time (docs/RELIABILITY.md),
# which can abort or skew a run of the real-time tests no matter what the code does. Those tests
# (marked e2e or browser) get up to two reruns; a rerun shows as "R" in the report, and a test
# that fails three times in a row still fails.
_RERUN = {"e2e", "browser"}


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if _RERUN & {m.name for m in item.iter_markers()} and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=2, reruns_delay=1))
