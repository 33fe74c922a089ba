"""Feasibility fan-out through a zenoh router (clients/feasibility_fanout.py, docs/FEASIBILITY.md).

Real processes on loopback: ``adl-motion router``, ``adl-motion serve`` instances that connect to it as
peers, and a batch client that knows only the router and discovers the instances by their liveliness
tokens. One instance is SIGKILLed mid-batch (its process group: the service and its worker) and
another joins mid-batch; every goal must be answered exactly once.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from planner.errors import InvalidInput
from planner.feasibility import Journal, load_goal_set, run_feasibility
from service import protocol as P
from tests.service.procs import ROOT, free_port, peer_to_router, service, terminate, wait_for, zenoh_router

SLOW_GOAL_S = 0.5  # the fake planner sleeps this long per goal ("planner": "sleep:S"), so goals are in flight at the kill


def _wait_ready(router: str, ids, timeout: float = 60.0) -> None:
    """Every instance answers its own status key through the router with its worker ready."""
    from clients.client import Client
    from service.config import Keys

    c = wait_for(lambda: Client(connect=router, timeout_s=5), 30, "client session to the router", interval=0.3)
    try:
        for iid in ids:
            wait_for(lambda: c.request(Keys().instance(iid, "service/status"), None, 2.0)["workers"]["ready"] >= 1,
                     timeout, f"instance {iid}", interval=0.3)
    finally:
        c.close()


@pytest.mark.e2e
def test_router_fanout_exactly_once_when_an_instance_is_killed_and_another_joins(tmp_path):
    goals = {"name": "routed", "seed": 7,
             "goals": [{"id": f"j{k:02d}", "joints": [0.02 * k, -0.4, -1.1, 0.0, 1.5, 0.0], "planner": f"sleep:{SLOW_GOAL_S}"}
                       for k in range(24)]}
    n = len(goals["goals"])
    with contextlib.ExitStack() as stack:
        router = stack.enter_context(zenoh_router(tmp_path, free_port()))
        cfg = peer_to_router(tmp_path, router)
        procs = {iid: stack.enter_context(service(tmp_path, free_port(), instance_id=iid, config=cfg)) for iid in ("a", "b", "c")}
        _wait_ready(router, procs)
        late: dict[str, subprocess.Popen] = {}
        stack.callback(lambda: [terminate(p) for p in late.values()])

        lock = threading.Lock()
        dispatched: dict[str, list[str]] = {}
        killed, late_started, late_working = threading.Event(), threading.Event(), threading.Event()

        def on_dispatch(iid, job):
            with lock:
                dispatched.setdefault(iid, []).append(job.id)
                total = sum(map(len, dispatched.values()))
                kill = iid == "a" and len(dispatched["a"]) == 2 and not killed.is_set()
                if kill:
                    killed.set()
            if kill:
                # SIGKILL the instance and its worker while this, its second goal, is in flight
                threading.Timer(0.05, os.killpg, (procs["a"].pid, signal.SIGKILL)).start()
                late["d"] = _spawn_serve(tmp_path, "d", cfg)  # and start a fourth instance mid-batch
                late_started.set()
            if iid == "d":
                late_working.set()
            elif late_started.is_set() and total >= n // 2:
                # hold the old instances back until the newcomer has taken a goal (it needs a few seconds to start)
                late_working.wait(60)

        journal = tmp_path / "routed.jsonl"
        doc = run_feasibility(goals, journal=journal,
                              service_options={"routers": [router], "timeout_s": 60, "on_dispatch": on_dispatch})

    ids = [r["id"] for r in doc["results"]]
    assert ids == [g["id"] for g in goals["goals"]]  # every goal exactly once, in goal order
    lines = journal.read_text().splitlines()
    assert len(lines) == 1 + n and len({json.loads(x)["id"] for x in lines[1:]}) == n  # one journal line per goal
    assert sorted(r["id"] for r in Journal(journal).done.values()) == sorted(ids)
    fo = doc["summary"]["fanout"]
    assert fo["sources"] == [router] and set(fo["via"].values()) == {router}
    assert killed.is_set() and "a" in fo["dead"]
    assert fo["duplicates"] == 0 and fo["failed"] == 0 and fo["retried"] >= 1
    assert "d" in fo["joined_late"] and fo["answered_by"]["d"] >= 1, fo
    assert sum(fo["answered_by"].values()) == n
    by_id = {r["id"]: r for r in doc["results"]}
    lost = [g for g in dispatched["a"] if by_id[g]["served_by"] != "a"]
    assert lost, "the goal in flight at the kill was answered by another instance"
    assert all(by_id[g]["served_by"] in ("b", "c", "d") for g in lost)
    assert all(r["reason"] == "ok" and r["feasible"] for r in doc["results"])
    assert all(r["seed"] == 7 for r in doc["results"])  # the fake planner echoes the seed it was sent


def _spawn_serve(tmp_path, iid, cfg):
    from tests.service.procs import FAKE, spawn

    return spawn(["serve", "--listen", f"tcp/127.0.0.1:{free_port()}", "--planner-factory", FAKE, "--instance-id", iid,
                  "--config", str(cfg)], tmp_path / f"serve-{iid}.log")


# -- bad input --------------------------------------------------------------------------------

def _cli(*args, timeout=60):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-m", "clients.cli", "feasibility", *args, "--json"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=timeout)
    return p.returncode, json.loads(p.stdout.strip().splitlines()[-1])


def test_cli_unreachable_router_is_a_structured_error(tmp_path):
    code, doc = _cli("--router", f"tcp/127.0.0.1:{free_port()}")
    assert code == 2 and doc["ok"] is False
    err = doc["error"]
    assert err["code"] == "service_unavailable" and err["detail"]["field"] == "router"
    assert "cannot reach the zenoh router" in err["message"] and "adl-motion router" in err["message"]


def test_cli_missing_zenoh_config_and_bad_options(tmp_path):
    code, doc = _cli("--config", str(tmp_path / "nope.json5"))
    assert code == 2 and doc["error"]["detail"]["field"] == "config" and "not found" in doc["error"]["message"]
    code, doc = _cli("--service-slots", "2")
    assert code == 2 and doc["error"]["code"] == "invalid_arguments" and doc["error"]["detail"]["field"] == "service"
    code, doc = _cli("--router", "tcp/127.0.0.1:1", "--service-slots", "0")
    assert code == 2 and doc["error"]["detail"]["field"] == "service-slots"


@pytest.mark.e2e
def test_router_without_instances_names_the_problem(tmp_path):
    with zenoh_router(tmp_path, free_port()) as router:
        with pytest.raises(InvalidInput) as ei:
            run_feasibility({"goals": [{"id": "j", "joints": [0, 0, 0, 0, 0, 0]}]},
                            service_options={"routers": [router], "connect_wait_s": 1.0})
    e = ei.value
    assert e.code == "service_unavailable" and e.detail["field"] == "router"
    assert "no adl-motion serve instance found" in e.message and "alive/service/<id>" in e.message


# -- what goes over the wire -------------------------------------------------------------------

VARIANTS = {"seed": 5, "mounts": {"high": {"position": [0.18, -0.41, 0.70], "side": "right"}},
            "goals": [
                {"id": "cup", "adl": "table_pick", "user_size": ["p05", "p95"], "mode": "reach"},
                {"id": "free", "joints": [0.2, -0.4, -1.1, 0, 1.5, 0], "mount": ["default", "high"], "seed": 3},
                {"id": "far", "pose": {"position": [0.45, -0.1, 0.1], "rpy": [3.14159, 0, 0]}, "payload_kg": 1,
                 "time_budget_s": 2.0},
                {"id": "shelf", "adl": "table_pick", "seed": 2, "payload_kg": 0.5},
                {"id": "g", "grid": {"frame": "wheelchair", "x": [0.3, 1.2, 2], "y": -0.4, "z": 0.8}},
            ]}


def test_wire_goals_carry_every_option_and_validate():
    from clients.feasibility_fanout import wire_goal

    jobs = load_goal_set(VARIANTS).jobs
    docs = [wire_goal(j) for j in jobs]
    P.validate(P.FeasibilityRequest, {"goals": docs})  # the service takes every one of them
    by_id = {d["id"]: d for d in docs}
    assert by_id["cup|user_size=p95"] == {"id": "cup|user_size=p95", "mode": "reach", "adl": "table_pick", "seed": 5,
                                          "scene": "table", "user_size": "p95"}  # base scene, not this machine's variant file
    assert by_id["free|mount=high"]["mount"] == {"id": "high", "position": [0.18, -0.41, 0.70], "rpy": [0.0, 0.0, 0.0],
                                                 "side": "right"}
    assert by_id["free|mount=default"]["mount"] == "default" and by_id["free|mount=default"]["seed"] == 3
    assert by_id["far"]["time_budget_s"] == 2.0 and by_id["far"]["payload_kg"] == 1.0 and by_id["far"]["mode"] == "plan"


@pytest.mark.e2e
def test_results_through_the_service_equal_the_local_run(tmp_path):
    """The real planner in one instance behind a router: every option gives the same verdict as locally."""
    from planner.api import Planner

    local = run_feasibility(VARIANTS, planner=Planner())
    with contextlib.ExitStack() as stack:
        router = stack.enter_context(zenoh_router(tmp_path, free_port()))
        stack.enter_context(service(tmp_path, free_port(), instance_id="real", config=peer_to_router(tmp_path, router),
                                    factory="planner.api:Planner"))
        _wait_ready(router, ["real"], timeout=120)
        # the client session from the shipped example config, pointed at this router
        cfg = tmp_path / "client.json5"
        cfg.write_text((ROOT / "examples/zenoh/client-to-router.json5").read_text().replace("tcp/router.lan:7447", router))
        remote = run_feasibility(VARIANTS, service_options={"config_file": str(cfg), "timeout_s": 120})

    def strip(doc):
        return [{k: v for k, v in r.items() if k not in ("ms", "planning_ms", "served_by")} for r in doc["results"]]

    assert remote["summary"]["fanout"]["answered_by"] == {"real": len(local["results"])}
    assert remote["summary"]["service"] == [str(cfg)]
    assert strip(remote) == strip(local)
    modes = {r["id"]: r["mode"] for r in remote["results"]}
    assert modes["cup|user_size=p95"] == "reach" and modes["far"] == "plan"


def test_example_zenoh_configs_parse():
    import zenoh

    modes = {f.stem: zenoh.Config.from_file(str(f)).get_json("mode") for f in (ROOT / "examples/zenoh").glob("*.json5")}
    assert modes == {"peer-to-router": '"peer"', "client-to-router": '"client"', "router": '"router"'}
