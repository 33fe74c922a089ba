"""The service's feasibility query fanned out to a Dask cluster (``serve --dask``, docs/FEASIBILITY.md).

Real processes on loopback: a LocalCluster (two worker processes with the real Planner) in this
process, ``adl-motion serve --dask tcp://...`` whose own planning pool runs the fake planner (so a
reply that came from the pool instead of the cluster could not match), and a zenoh client. Oracle:
the same goals judged in this process by the local engine.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from distributed import LocalCluster

from harness.procs import ROOT, free_port, spawn, terminate, wait_for
from planner.api import Planner
from planner.feasibility import run_feasibility

TOOL_DOWN = [3.141592653589793, 0.0, 0.0]
GOALS = [
    {"id": "cup", "adl": "table_pick", "mode": "reach"},
    {"id": "cup_p95", "adl": "table_pick", "mode": "reach", "user_size": "p95"},
    {"id": "far", "pose": {"position": [1.3, 0.0, 0.3], "rpy": TOOL_DOWN}, "mode": "reach"},
    {"id": "free", "joints": [0.2, -0.4, -1.1, 0.0, 1.5, 0.0]},  # plan mode
    {"id": "heavy", "joints": [-1.5708, 1.0, -2.0, 0.0, 0.0, 0.0], "payload_kg": 4.1, "mode": "reach"},
]


def _strip(results):
    return [{k: v for k, v in r.items() if k not in ("ms", "planning_ms")} for r in results]


@pytest.mark.e2e
def test_service_feasibility_on_a_dask_cluster_equals_the_local_run(tmp_path):
    from clients.client import Client

    local = run_feasibility({"goals": GOALS}, planner=Planner())
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0") as cluster:
        port = free_port()
        proc = spawn(["serve", "--listen", f"tcp/127.0.0.1:{port}", "--dask", cluster.scheduler_address,
                      "--planner-factory", "harness.fake_planner:FakePlanner"], tmp_path / "serve.log")
        try:
            c = wait_for(lambda: Client(connect=f"tcp/127.0.0.1:{port}", timeout_s=5), 90, "service", interval=0.3)
            try:
                st = wait_for(lambda: c.status(), 90, "service status", interval=0.3)
                assert st["dask"]["scheduler"] == cluster.scheduler_address and st["dask"]["workers"] == 2
                reply = c.feasibility(GOALS, timeout=300)
            finally:
                c.close()
        finally:
            terminate(proc)
    assert reply["summary"]["engine"] == "dask", reply["summary"]
    assert _strip(reply["results"]) == _strip(local["results"])


def test_serve_with_an_unreachable_scheduler_is_a_structured_error():
    address = f"tcp://127.0.0.1:{free_port()}"
    p = subprocess.run([sys.executable, "-m", "clients.cli", "serve", "--listen", f"tcp/127.0.0.1:{free_port()}",
                        "--dask", address, "--planner-factory", "harness.fake_planner:FakePlanner", "--json"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 2, p.stderr[-2000:]
    err = json.loads(p.stdout)["error"]
    assert err["code"] == "scheduler_unreachable" and err["detail"]["address"] == address


def test_example_zenoh_configs_parse():
    import zenoh

    modes = {f.stem: zenoh.Config.from_file(str(f)).get_json("mode") for f in (ROOT / "examples/zenoh").glob("*.json5")}
    assert modes == {"peer-to-router": '"peer"', "client-to-router": '"client"', "router": '"router"'}
