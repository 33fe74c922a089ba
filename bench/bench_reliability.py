"""Reliability figures (issue 8): invariant suites, bad-input flood, load. -> bench/results/reliability.json

    python -m bench.bench_reliability --invariants   # >= 10,000 ruckig stop/connection cases, >= 1,000 plans
    python -m bench.bench_reliability --flood        # 10,000 bad requests, RSS of the service
    python -m bench.bench_reliability --load         # 16 clients x 100 mixed requests while an execution streams
    python -m bench.bench_reliability                # all three

Each section replaces its own entry in the JSON file; docs/RELIABILITY.md quotes them.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import random
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench.common import RESULTS, write_result  # noqa: E402

OUT = RESULTS / "reliability.json"


def _save(section: str, doc: dict) -> None:
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data[section] = {**doc, "recorded": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    for key in ("name", "date", "machine"):  # write_result's own, from the run before
        data.pop(key, None)
    write_result("reliability", data)


# -- invariants ------------------------------------------------------------------------------------
def _plan_chunk(args) -> dict:
    seeds, = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from planner.api import Planner
    from harness.invariant_cases import plan_case

    planners = {}

    def pf(scene):
        if scene not in planners:
            planners[scene] = Planner(scene=scene)
        return planners[scene]

    out = {"tried": 0, "planned": 0, "samples": 0, "violations": 0, "by_check": Counter(), "refused": Counter(),
           "examples": [], "max_torque_ratio": 0.0, "max_speed_ratio": 0.0}
    for s in seeds:
        r = plan_case(pf, np.random.default_rng(10_000 + s), s)
        out["tried"] += 1
        if not r["ok"]:
            out["refused"][r["code"]] += 1
            continue
        out["planned"] += 1
        out["samples"] += r["samples"]
        out["violations"] += len(r["violations"])
        out["max_torque_ratio"] = max(out["max_torque_ratio"], r["max_torque_ratio"])
        out["max_speed_ratio"] = max(out["max_speed_ratio"], r["max_speed_ratio"])
        for v in r["violations"]:
            out["by_check"][v["check"]] += 1
        if r["violations"] and len(out["examples"]) < 5:
            out["examples"].append({"doc": r["doc"], "violations": r["violations"][:3]})
    return out


def bench_invariants(n_ruckig: int, n_plans: int, procs: int) -> dict:
    from harness.invariant_cases import connect_case, stop_case

    t0 = time.monotonic()
    rng = np.random.default_rng(20260)
    totals = Counter()
    samples = 0
    for i in range(n_ruckig // 2):
        for case in (stop_case, connect_case):
            totals.update(case(rng))
    ruckig_s = time.monotonic() - t0
    print(f"ruckig: {n_ruckig} streams, violations {sum(totals.values())} ({ruckig_s:.1f} s)", flush=True)
    t1 = time.monotonic()
    seeds = list(range(n_plans))
    chunks = [(seeds[i::procs],) for i in range(procs)]
    with mp.get_context("spawn").Pool(procs) as pool:
        parts = pool.map(_plan_chunk, chunks)
    agg = {"tried": 0, "planned": 0, "samples": 0, "violations": 0, "by_check": Counter(), "refused": Counter(),
           "examples": [], "max_torque_ratio": 0.0, "max_speed_ratio": 0.0}
    for p in parts:
        for k in ("tried", "planned", "samples", "violations"):
            agg[k] += p[k]
        agg["by_check"].update(p["by_check"])
        agg["refused"].update(p["refused"])
        agg["examples"] += p["examples"]
        agg["max_torque_ratio"] = max(agg["max_torque_ratio"], p["max_torque_ratio"])
        agg["max_speed_ratio"] = max(agg["max_speed_ratio"], p["max_speed_ratio"])
    doc = {"ruckig": {"streams": n_ruckig, "violations": int(sum(totals.values())), "by_check": dict(totals),
                      "seconds": round(ruckig_s, 1)},
           "plans": {**{k: v for k, v in agg.items() if k not in ("by_check", "refused")}, "by_check": dict(agg["by_check"]),
                     "refused": dict(agg["refused"]), "seconds": round(time.monotonic() - t1, 1), "processes": procs}}
    print(json.dumps(doc, indent=1), flush=True)
    _save("invariants", doc)
    return doc


# -- flood ------------------------------------------------------------------------------------------
def bench_flood(n: int) -> dict:
    from harness.fuzzlib import flood
    from harness.procs import free_port, ready_client, service

    with tempfile.TemporaryDirectory() as d:
        port = free_port()
        with service(Path(d), port) as svc:
            ready_client(port, arm=False).close()
            r = flood(f"tcp/127.0.0.1:{port}", n, threads=4, service_pid=svc.pid)
    rss = r["rss_kib"]
    warm = next(v for k, v in rss if k >= 2000)
    r["rss_mib"] = {"start": round(rss[0][1] / 1024, 1), "after_2k": round(warm / 1024, 1),
                    "end": round(rss[-1][1] / 1024, 1), "growth_after_2k": round((rss[-1][1] - warm) / 1024, 2)}
    print(json.dumps({k: v for k, v in r.items() if k != "rss_kib"}, indent=1), flush=True)
    _save("flood", r)
    return r


# -- load -------------------------------------------------------------------------------------------
def _load_client(i: int, port: int, per_client: int, stats: dict, kinds: Counter, lat: list, lock) -> None:
    from clients.client import Client
    from harness.fuzzlib import bad_request, is_structured
    rng = random.Random(i)
    c = Client(connect=f"tcp/127.0.0.1:{port}", timeout_s=60)
    plan_ids = []
    try:
        for j in range(per_client):
            r = rng.random()
            if r < 0.4:
                kind, key = "plan", c.keys.plan
                doc = {"joints": [round(rng.uniform(-1, 1), 3), round(rng.uniform(-0.5, 0.5), 3), -0.5, 0, 0.3, 0],
                       "id": f"c{i}-{j}"}
                payload = json.dumps(doc)
            elif r < 0.55 and plan_ids:
                kind, key, payload = "fetch", c.keys.plan_key(rng.choice(plan_ids)), None
            elif r < 0.65:
                kind, key = "feasibility", c.keys.feasibility
                payload = json.dumps({"goals": [{"id": "a", "joints": [0.1, 0, 0, 0, 0, 0]}]})
            elif r < 0.85:
                kind, key, payload = "status", c.keys.service_status, None
            else:
                ks, payload, _ = bad_request(rng)
                if ks in ("stop", "execute"):
                    ks = "plan"  # the load must not stop the execution it measures
                kind, key = "bad", f"adl/{c.keys.arm}/{ks}"
            for attempt in range(20):
                t0 = time.monotonic()
                replies = list(c.session.get(key, payload=payload, timeout=60))
                dt = time.monotonic() - t0
                with lock:
                    stats["sent"] += 1
                    kinds[kind] += 1
                    lat.append(dt)
                    good = [x for x in replies if x.ok is not None]
                    if not good:
                        stats["lost"] += 1
                        break
                    stats["replies"] += 1
                    if len(replies) > 1:
                        stats["duplicated"] += 1
                    out = json.loads(good[0].ok.payload.to_bytes())
                    if not is_structured(out):
                        stats["unstructured"] += 1
                    if out.get("ok") is False and out["error"]["code"] == "busy":
                        stats["busy"] += 1
                        wait = out["error"].get("detail", {}).get("retry_after_s", 1.0)
                    else:
                        if attempt:
                            stats["busy_retried_ok"] += 1
                        if out.get("ok") is False:
                            stats["structured_errors"] += 1
                        else:
                            stats["ok"] += 1
                            if kind == "plan":
                                plan_ids.append(out["plan_id"])
                        break
                time.sleep(wait * (0.5 + rng.random()))
            else:
                with lock:
                    stats["gave_up_busy"] += 1
    finally:
        c.close()


def _load_process(args) -> dict:
    """One load-generator process: ``threads`` clients, each its own zenoh session (kept out of the
    process that records the stream, so the load's GIL contention does not distort the jitter figures)."""
    first, threads, port, per_client = args
    stats = Counter()
    kinds = Counter()
    lat: list[float] = []
    lock = threading.Lock()
    ts = [threading.Thread(target=_load_client, args=(first + k, port, per_client, stats, kinds, lat, lock))
          for k in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    return {"stats": dict(stats), "kinds": dict(kinds), "lat": lat}


def _clear_fault_at_rest(c, timeout_s: float = 5.0) -> None:
    """Clear the arm's fault once it has braked to rest (refused ``arm_moving`` until then)."""
    from clients.client import ServiceError

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            c.clear_fault()
            return
        except ServiceError as e:
            if e.code != "arm_moving":
                return
        time.sleep(0.1)


def _pct(a) -> dict:
    a = np.asarray(a if len(a) else [0.0], float)
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3),
            "max": round(float(a.max()), 2), "n": int(a.size)}


def _stream_stats(executions, rec, states, lo: float, hi: float) -> dict:
    """Executions that started in [lo, hi) and what streamed meanwhile: outcomes, setpoint receive
    jitter, the streamer's own lateness, the arm's state send intervals and send-to-receive delay."""
    runs, jit, timing, aborts = Counter(), [], [], []
    for eid, n, ev, t_start in executions:
        if not lo <= t_start < hi:
            continue
        runs[ev["event"] if ev["event"] != "aborted" else f"aborted:{ev.get('reason')}"] += 1
        if ev["event"] == "aborted":
            aborts.append({k: ev.get(k) for k in ("reason", "last_state_age_ms", "max_lateness_ms", "overruns")})
        if eid is None:
            continue
        sp = rec.setpoints(eid)
        if len(sp) > 10:
            jit.extend((np.abs(np.diff([x[0] for x in sp]) - 0.004) * 1e3).tolist())
        if ev.get("timing"):
            timing.append(ev["timing"])
    st = np.asarray([x for x in states if lo <= x[0] < hi] or [(0.0, 0.0)], float)
    return {"executions": dict(runs), "aborts": aborts, "receive_interval_jitter_ms": _pct(jit),
            "streamer_lateness_ms": {"p99_max": max((t["lateness_p99_ms"] for t in timing), default=None),
                                     "max": max((t["lateness_max_ms"] for t in timing), default=None),
                                     "overruns": sum(t["overruns"] for t in timing)},
            "arm_state_send_interval_ms": _pct(np.diff(st[:, 1]) * 1e3),
            "arm_state_transit_ms": _pct((st[:, 0] - st[:, 1]) * 1e3)}


def _probe(conn, stop) -> None:
    """The machine's floor: a bare 4 ms SCHED_FIFO loop (no zenoh, no work); (deadline, lateness) per cycle."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (OSError, AttributeError):
        pass
    out, t0, k = [], time.monotonic(), 0
    while not stop.is_set():
        k += 1
        deadline = t0 + k * 0.004
        rem = deadline - time.monotonic()
        if rem > 0:
            time.sleep(rem)
        now = time.monotonic()
        if now - deadline > 0.1:  # re-anchor after a long stall, like the streamer
            t0, k = now, 0
        out.append((deadline, now - deadline))
    conn.send(out)


def bench_load(clients: int = 16, per_client: int = 100, workers: int = 2, queue: int = 8,
               heartbeat_ms: float = 40.0, idle_s: float = 20.0, rounds: int = 2, save: bool = True) -> dict:
    """``rounds`` bursts of ``clients`` x ``per_client`` mixed requests while one more client executes
    motions back to back; an idle phase of ``idle_s`` first, with the same executions and no load, is
    the control (this VM stalls on its own: the question is what the load adds)."""
    from clients.client import ServiceError
    from harness.e2e_helpers import Recorder
    from harness.procs import free_port, plan_from_arm, ready_client, service, sim_arm

    LONG, HOME = [1.0, -0.3, -0.5, 0.6, 0.5, 0.8], [0.0, 0.0, -0.2, 0.0, 0.3, 0.0]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        port = free_port()
        with service(tmp, port, workers=workers, queue=queue, heartbeat_ms=heartbeat_ms), sim_arm(tmp, port):
            exec_c = ready_client(port, workers=workers)
            rec = Recorder(exec_c)
            requests_before = exec_c.status()["requests"]
            stats = {"sent": 0, "replies": 0, "lost": 0, "duplicated": 0, "busy": 0, "busy_retried_ok": 0,
                     "gave_up_busy": 0, "structured_errors": 0, "ok": 0, "unstructured": 0}
            kinds = Counter()
            lat: list[float] = []
            stop = threading.Event()
            executions = []  # (execution_id, n_setpoints, final event, t_start)

            def executor_loop():
                while not stop.is_set():
                    q = np.array(exec_c.status()["arm"]["q"])
                    goal = HOME if np.abs(q - np.array(HOME)).max() > 0.5 else LONG
                    t_start = time.monotonic()
                    try:
                        plan = plan_from_arm(exec_c, goal)
                        t_start = time.monotonic()
                        ex = exec_c.execute(plan["plan_id"])
                        ev = ex.wait(30)
                        executions.append((ex.execution_id, plan["n_setpoints"], ev, t_start))
                        if ev.get("reason") == "arm_fault":  # kept by the arm until cleared (docs/PROTOCOL.md)
                            _clear_fault_at_rest(exec_c)
                    except ServiceError as e:
                        executions.append((None, 0, {"event": "refused", "code": e.code}, t_start))
                        time.sleep(0.5)

            ex_t = threading.Thread(target=executor_loop)
            ctx = mp.get_context("spawn")
            probe_stop = ctx.Event()
            probe_rx, probe_tx = ctx.Pipe(duplex=False)
            probe = ctx.Process(target=_probe, args=(probe_tx, probe_stop), daemon=True)
            probe.start()
            time.sleep(1.0)
            t_idle = time.monotonic()
            ex_t.start()
            time.sleep(idle_s)
            t0 = time.monotonic()
            procs = 4
            per_proc = clients // procs
            with mp.get_context("spawn").Pool(procs) as pool:
                for _ in range(rounds):
                    parts = pool.map(_load_process, [(i * per_proc, per_proc, port, per_client) for i in range(procs)])
                    for part in parts:
                        for k, v in part["stats"].items():
                            stats[k] = stats.get(k, 0) + v
                        kinds.update(part["kinds"])
                        lat.extend(part["lat"])
            t1 = time.monotonic()
            probe_stop.set()
            floor = np.asarray(probe_rx.recv() or [(0.0, 0.0)], float)
            probe.join(5)
            stop.set()
            ex_t.join(60)
            requests_after = exec_c.status()["requests"]
            with rec.lock:
                states = [x for x in rec.state_times if x[1] is not None]
            idle = _stream_stats(executions, rec, states, t_idle, t0)
            load = _stream_stats(executions, rec, states, t0, t1)
            rec.close()
            exec_c.close()
    latency = np.asarray(lat or [0.0]) * 1e3
    doc = {"clients": clients, "per_client": per_client, "rounds": rounds, "workers": workers, "queue_max": queue,
           "heartbeat_ms": heartbeat_ms, "logical_requests": clients * per_client * rounds, "load_wall_s": round(t1 - t0, 1),
           "idle_wall_s": round(t0 - t_idle, 1), **stats, "kinds": dict(kinds),
           "service_request_counter_delta": requests_after - requests_before,
           "latency_ms": {"p50": round(float(np.percentile(latency, 50)), 2), "p99": round(float(np.percentile(latency, 99)), 2),
                          "max": round(float(latency.max()), 1)},
           "streaming_idle": idle, "streaming_under_load": load,
           "machine_floor_fifo_4ms_loop_lateness_ms": {
               "idle": _pct(floor[(floor[:, 0] >= t_idle) & (floor[:, 0] < t0), 1] * 1e3),
               "under_load": _pct(floor[(floor[:, 0] >= t0) & (floor[:, 0] < t1), 1] * 1e3)}}
    doc["_executions"] = [(eid, n, ev.get("event"), ev.get("reason") or ev.get("code")) for eid, n, ev, _ in executions]
    if save:
        print(json.dumps({k: v for k, v in doc.items() if k != "_executions"}, indent=1), flush=True)
        _save("load" if heartbeat_ms == 40.0 else f"load_heartbeat_{heartbeat_ms:g}ms",
              {k: v for k, v in doc.items() if k != "_executions"})
    return doc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--invariants", action="store_true")
    ap.add_argument("--flood", action="store_true")
    ap.add_argument("--load", action="store_true")
    ap.add_argument("--ruckig-cases", type=int, default=10_000)
    ap.add_argument("--plans", type=int, default=1_000)
    ap.add_argument("--procs", type=int, default=2)
    ap.add_argument("--requests", type=int, default=10_000)
    ap.add_argument("--clients", type=int, default=16)
    ap.add_argument("--per-client", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=2, help="load bursts of clients x per-client requests (default 2)")
    ap.add_argument("--idle-s", type=float, default=20.0, help="the no-load control phase before the load (default 20 s)")
    ap.add_argument("--heartbeat-ms", type=float, default=40.0, help="the service's heartbeat for the load run (default: the product's 40)")
    a = ap.parse_args(argv)
    every = not (a.invariants or a.flood or a.load)
    if a.invariants or every:
        bench_invariants(a.ruckig_cases, a.plans, a.procs)
    if a.flood or every:
        bench_flood(a.requests)
    if a.load or every:
        bench_load(a.clients, a.per_client, heartbeat_ms=a.heartbeat_ms, idle_s=a.idle_s, rounds=a.rounds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
