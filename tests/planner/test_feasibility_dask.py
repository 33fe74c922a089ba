"""Feasibility on Dask (planner/feasibility/dask_runner.py): a real LocalCluster on loopback, two
worker processes with the real Planner. Oracle: the same goals judged in this process by the local
engine (``run_feasibility(..., planner=...)``), which shares no scheduling code with Dask.

Faults: a worker SIGKILLed mid-batch, a goal that kills every worker judging it, an unreachable
scheduler, and a SIGKILLed CLI (no worker may outlive it)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import dask
import pytest
from distributed import Client, LocalCluster

from planner.api import Planner
from planner.feasibility import Journal, load_goal_set, run_feasibility
from planner.feasibility.dask_runner import DaskEngine
from tests.planner.feasibility_helpers import POISON, ROOT, CrashingPlanner, sigkill_leaves_no_worker

TOOL_DOWN = [3.141592653589793, 0.0, 0.0]
GRID = {"name": "grid", "mode": "reach", "goals": [
    {"id": "g", "grid": {"frame": "wheelchair", "x": [0.0, 0.9, 6], "y": [-1.0, 0.0, 6], "z": [0.2, 1.3, 5]}},  # 180 goals
    {"id": "far", "pose": {"position": [1.3, 0.0, 0.3], "rpy": TOOL_DOWN}},
    {"id": "heavy", "joints": [-1.5708, 1.0, -2.0, 0.0, 0.0, 0.0], "payload_kg": 4.1},
]}
PLAN_FEW = {"name": "plan-few", "mode": "plan", "goals": [
    {"id": "cup", "adl": "table_pick"}, {"id": "heavy", "adl": "hold_heavy"},
    {"id": "free", "joints": [0.2, -0.4, -1.1, 0.0, 1.5, 0.0]},
]}


def _strip(doc):
    return [{k: v for k, v in r.items() if k not in ("ms", "planning_ms")} for r in doc["results"]]


@pytest.fixture(scope="module")
def planner():
    return Planner()


@pytest.fixture(scope="module")
def cluster():
    # allowed-failures 1: a task dies with at most two workers before KilledWorker (the default 3
    # makes the poison test restart eight workers instead of four)
    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0") as c:
            with DaskEngine(c.scheduler_address) as engine:
                yield c, engine


def test_table1_reach_and_a_grid_equal_the_local_engine(cluster, planner):
    _, engine = cluster
    for doc in ({"mode": "reach"}, GRID):
        goals = None if doc.get("goals") is None else doc
        local = run_feasibility(goals, mode="reach", planner=planner)
        remote = run_feasibility(goals, mode="reach", dask=engine)
        assert _strip(remote) == _strip(local)
        s = remote["summary"]
        assert s["engine"] == "dask" and local["summary"]["engine"] == "local"
        assert s["workers"] == 2 and s["dask"]["scheduler"] == engine.scheduler
    assert remote["summary"]["dask"]["tasks"] < len(remote["results"])  # reach goals go in chunks


def test_plan_mode_equals_the_local_engine(cluster, planner):
    _, engine = cluster
    local = run_feasibility(PLAN_FEW, planner=planner)
    remote = run_feasibility(PLAN_FEW, dask=engine)
    assert _strip(remote) == _strip(local)
    by_id = {r["id"]: r for r in remote["results"]}
    assert by_id["free"]["feasible"] and by_id["free"]["plan_id"] == {r["id"]: r for r in local["results"]}["free"]["plan_id"]
    assert by_id["heavy"]["reason"] == "payload_limit"


# Plan-mode goals of every kind: ADLs in four scenes (every move direct or an IK chain), a joint goal
# OMPL must plan around the wheelchair (a seeded RRTConnect), a payload refusal, a goal in collision,
# the bite presentation (feed).
MIXED = {"name": "mixed", "mode": "plan", "goals": [
    *PLAN_FEW["goals"], {"id": "floor", "adl": "ground_pick"}, {"id": "door", "adl": "door_open"},
    {"id": "spoon", "adl": "feed"}, {"id": "around", "joints": [3.0, 0.2, -1.5, 0.0, 1.0, 0.0]},
    {"id": "seat", "joints": [0.0, 1.2, -0.3, 0.0, 0.0, 0.0]},  # the goal is in the wheelchair's seat
]}


def test_verdicts_do_not_depend_on_order_worker_count_or_history(cluster):
    """The same goals judged forward in a fresh process, backward on two Dask workers that judged
    other batches before (each goal lands on whichever worker is free), and backward on two local
    pool workers: the same result for every goal, bit for bit (floats included)."""
    _, engine = cluster
    backward = {**MIXED, "goals": MIXED["goals"][::-1]}
    fresh = run_feasibility(MIXED, planner=Planner())
    on_dask = run_feasibility(backward, dask=engine)
    on_pool = run_feasibility(backward, workers=2)
    by_id = {name: {r["id"]: r for r in _strip(doc)} for name, doc in (("fresh", fresh), ("dask", on_dask), ("pool", on_pool))}
    assert by_id["dask"] == by_id["fresh"] and by_id["pool"] == by_id["fresh"]
    assert on_dask["summary"]["workers"] == on_pool["summary"]["workers"] == 2
    reasons = {gid: r["reason"] for gid, r in by_id["fresh"].items()}
    assert reasons["around"] == "ok" and reasons["heavy"] == "payload_limit" and reasons["spoon"] == "ok"
    assert reasons["seat"] == "collision", reasons


def test_a_worker_killed_mid_batch_loses_nothing(cluster, planner, tmp_path):
    c, engine = cluster
    goals = {"name": "kill", "goals": [{"id": f"j{k}", "joints": [0.1 * k, -0.4, -1.1, 0.0, 1.5, 0.0]} for k in range(8)]
             + GRID["goals"][:1]}
    killed = {}
    with Client(c.scheduler_address, set_as_default=False) as spy:
        pids = spy.run(os.getpid)

        def kill_one_busy_worker(res):
            if killed:
                return
            busy = [w for w, keys in spy.processing().items() if keys and w in pids]
            if busy:  # SIGKILL a worker that has a goal in flight
                killed[busy[0]] = spy.processing()[busy[0]]
                os.kill(pids[busy[0]], signal.SIGKILL)

        journal = tmp_path / "kill.jsonl"
        doc = run_feasibility(goals, dask=engine, journal=journal, on_result=kill_one_busy_worker)
    assert killed and all(killed.values())
    ids = [r["id"] for r in doc["results"]]
    expected = [j.id for j in load_goal_set(goals).jobs]
    assert ids == expected and len(set(ids)) == len(ids)  # each goal once, in goal order
    lines = journal.read_text().splitlines()
    assert len(lines) == 1 + len(ids)  # header + one line per goal: nothing twice, nothing lost
    assert sorted(r["id"] for r in Journal(journal).done.values()) == sorted(ids)
    assert _strip(doc) == _strip(run_feasibility(goals, planner=planner))
    assert not any(r["reason"] == "internal_error" for r in doc["results"])


def test_a_goal_that_kills_its_worker_every_time_is_an_internal_error(cluster, planner):
    c, _ = cluster
    goals = {"name": "poison", "mode": "reach", "goals": [
        {"id": "before", "joints": [0.1, -0.4, -1.1, 0.0, 1.5, 0.0]},
        {"id": "poison", "joints": POISON},
        *[{"id": f"after{k}", "joints": [0.05 * k, -0.5, -1.0, 0.0, 1.5, 0.0]} for k in range(30)],
    ]}
    with DaskEngine(c.scheduler_address, planner_factory=CrashingPlanner) as engine:
        doc = run_feasibility(goals, dask=engine)
    by_id = {r["id"]: r for r in doc["results"]}
    assert by_id["poison"]["reason"] == "internal_error" and by_id["poison"]["engine_error"] == "killed_worker"
    assert "poison" in doc["summary"]["dask"]["killed_goals"] and doc["summary"]["dask"]["killed_goals"] == ["poison"]
    others = {**goals, "goals": [g for g in goals["goals"] if g["id"] != "poison"]}
    assert [r for r in _strip(doc) if r["id"] != "poison"] == _strip(run_feasibility(others, planner=planner))


def _page_faults_of_a_plan(dask_worker=None) -> int:
    """Minor page faults of this thread judging the cup ADL (judged once before: warm)."""
    import resource

    from planner.feasibility import load_goal_set
    from planner.feasibility.dask_runner import plugin_name
    from planner.feasibility.judge import evaluate

    planner = dask_worker.plugins[plugin_name(Planner)].planner if dask_worker else Planner()
    job = load_goal_set({"goals": [{"id": "cup", "adl": "table_pick"}]}).jobs[0]
    evaluate(planner, job)
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    evaluate(planner, job)
    return resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before


def test_dask_workers_plan_as_a_pool_worker_does(cluster):
    """A Dask worker judges a goal as a process of its own does: glibc's thresholds keep large arrays
    on the heap, whatever the Nanny's MALLOC_TRIM_THRESHOLD_ (with it, every array over 128 KiB was
    an mmap: about 15,000 page faults a Table 1 goal instead of 450), and the statistical profiler
    (100 GIL hand-offs a second) is stopped. On the test's cluster, started with Dask's defaults."""
    c, engine = cluster
    with Client(c.scheduler_address, set_as_default=False) as spy:
        spy.wait_for_workers(2, timeout=120)  # a worker killed by an earlier test is restarted by its Nanny
        assert set(spy.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()) == {"65536"}  # what the Nanny set
        faults = spy.run(_page_faults_of_a_plan)
        profiling = spy.run(lambda dask_worker: sorted(set(dask_worker.periodic_callbacks) & {"profile", "profile-cycle"}))
    here = _page_faults_of_a_plan()
    assert all(f <= 3 * here + 2000 for f in faults.values()), (faults, here)
    assert list(profiling.values()) == [[], []]


def _cli(*args, timeout=120):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", "clients.cli", "feasibility", *args, "--json"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_unreachable_scheduler_is_a_structured_error_naming_it():
    from harness.procs import free_port

    address = f"tcp://127.0.0.1:{free_port()}"
    p = _cli("--dask", address)
    assert p.returncode == 2, p.stderr[-2000:]
    err = json.loads(p.stdout)["error"]
    assert err["code"] == "scheduler_unreachable" and err["detail"]["address"] == address and address in err["message"]
    p = _cli("--dask", "udp://nowhere")
    assert p.returncode == 2 and json.loads(p.stdout)["error"]["detail"]["field"] == "dask"


def test_cli_dask_local_reply_says_the_engine(tmp_path):
    p = _cli("--mode", "reach", "--dask", "local", "--workers", "2", "--csv", str(tmp_path / "t.csv"), timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(p.stdout)["summary"]
    assert s["engine"] == "dask" and s["workers"] == 2 and s["n"] == 11 and s["dask"]["scheduler"].startswith("local (tcp://")
    assert s["dask"]["dashboard"] is None  # bokeh is not installed: no dashboard is claimed
    assert len((tmp_path / "t.csv").read_text().splitlines()) == 12


def test_sigkill_of_the_cli_leaves_no_dask_worker(tmp_path):
    out = sigkill_leaves_no_worker(tmp_path, "--dask", "local", "--workers", "2")
    assert len(out["descendants"]) >= 2, out
    assert out["alive_after"] == [], out
    assert len(Journal(tmp_path / "big.jsonl").done) >= out["journal_lines"] - 2
