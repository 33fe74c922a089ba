"""Load (issue 8 §3), a smaller run of `bench.bench_reliability --load` in `make test`: concurrent clients
of mixed requests against a 2-worker service with a short queue while motions execute back to back.

Asserted: every request answered exactly once with a structured reply (``busy`` ones retried after
their hint), and every execution during the load reaching a terminal event. Timing figures (jitter,
lateness, idle vs load) are the bench's, in docs/RELIABILITY.md, never asserted here.
"""

from __future__ import annotations

import pytest

from bench.bench_reliability import bench_load

pytestmark = pytest.mark.e2e


def test_concurrent_clients_lose_nothing_and_executions_end(tmp_path):
    doc = bench_load(clients=8, per_client=30, workers=2, queue=2, heartbeat_ms=250.0, idle_s=2.0, rounds=1, save=False)
    print(f"\nsent {doc['sent']}, busy {doc['busy']}, executions {doc['_executions']}")
    assert doc["lost"] == 0 and doc["duplicated"] == 0 and doc["unstructured"] == 0
    assert doc["replies"] == doc["sent"] and doc["gave_up_busy"] == 0
    assert doc["ok"] + doc["structured_errors"] == 8 * 30  # each logical request answered once, busy retries aside
    assert doc["service_request_counter_delta"] >= doc["sent"]  # the service saw every query (and the executor's own)
    ends = [e for e in doc["_executions"] if e[0] is not None]
    assert ends, doc["_executions"]
    assert all(ev in ("done", "stopped", "aborted") for _, _, ev, _ in ends), ends
