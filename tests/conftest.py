import os

# Keep tests reproducible and single-threaded enough for the 2-core CI machine.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

# Real processes on this shared VM: it loses its CPU for 40-150 ms at a time (docs/RELIABILITY.md).
# The e2e executions retry themselves, once, only on measured evidence of such a stall
# (harness/e2e_helpers.py, tests/e2e) and opt out of reruns (flaky(reruns=0)). The other
# real-process tests (faults, load, fuzz, browser) still get one rerun, not yet tied to a measured
# stall; a rerun shows as "R" in the report.
_RERUN = {"e2e", "browser"}


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if _RERUN & {m.name for m in item.iter_markers()} and not item.get_closest_marker("flaky"):
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=1))
