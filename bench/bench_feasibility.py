"""Feasibility throughput: goals/s for the Table 1 set (full planning) and a 1,000-goal position grid
(reach mode: IK + collision + static torque, no path; plus a 100-goal plan-mode sample of the same
grid), with 1 and 2 local workers and 1-3 `adl-motion serve` instances on loopback -- every ratio
measured in this one run, on this machine. Writes bench/results/feasibility.json.

Run: .venv/bin/python -m bench.bench_feasibility [--quick] [--service-only]
Two-worker figures use a warm pool (workers and their Planners built beforehand); the cold figure
(spawning included) is reported too. Service times are measured after the instances are up and
their workers ready: ``service_table1_plan`` with one client session per instance endpoint,
``service_router_table1_plan`` through a zenoh router (``adl-motion router``) with the instances
discovered by their liveliness tokens. ``--service-only`` measures just those two and updates them in
the existing results file (the local figures stay as they were).
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench.common import write_result  # noqa: E402

GRID_1000 = {"name": "grid1000", "goals": [{"id": "g", "grid": {
    "frame": "wheelchair", "x": [0.0, 0.9, 10], "y": [-1.0, 0.0, 10], "z": [0.2, 1.3, 10]}}]}  # tool down


def _grid(n_side: int, mode: str) -> dict:
    return {"name": f"grid{n_side ** 3}", "mode": mode, "goals": [{"id": "g", "grid": {
        "frame": "wheelchair", "x": [0.2, 0.8, n_side], "y": [-0.8, -0.2, n_side], "z": [0.3, 1.1, n_side]}}]}


def _timed(fn):
    t0 = time.perf_counter()
    doc = fn()
    dt = time.perf_counter() - t0
    s = doc["summary"]
    return {"goals": s["n"], "seconds": round(dt, 3), "goals_per_s": round(s["n"] / dt, 3), "feasible": s["feasible"],
            "by_reason": s["by_reason"]}, doc


def _verdicts(doc):
    return [(r["id"], r["feasible"], r["reason"]) for r in doc["results"]]


def run(quick: bool = False) -> dict:
    from planner.api import Planner
    from planner.feasibility import FeasibilityPool, run_feasibility

    out: dict = {"notes": [
        "plan mode = full pipeline per goal (IK, OMPL, TOPP-RA, 250 Hz setpoints, verification)",
        "reach mode = IK + collision + static gravity torque at the goal only (no path); used for the 1,000-goal grid",
        "2 cores shared with other engineers' test runs: ratios are noisy",
        "workers_2 = a warm FeasibilityPool (workers and their Planners already built); workers_2_cold includes spawning them (~3-5 s)",
    ]}
    planner = Planner()
    run_feasibility({"goals": [{"id": "warm", "joints": [0.2, -0.4, -1.1, 0, 1.5, 0]}]}, planner=planner)  # warm caches

    # -- Table 1, full planning -------------------------------------------------------------
    t1_1, d1 = _timed(lambda: run_feasibility(None, planner=planner))
    t1_2c, d2 = _timed(lambda: run_feasibility(None, workers=2))  # cold: includes spawning the workers
    with FeasibilityPool(2) as pool:
        pool.warm()
        t1_2, d2w = _timed(lambda: run_feasibility(None, pool=pool))
        grid = GRID_1000 if not quick else _grid(5, "reach")
        g2, dg2 = _timed(lambda: run_feasibility({**grid, "mode": "reach"}, pool=pool))
    out["table1_plan"] = {"workers_1": t1_1, "workers_2": t1_2, "workers_2_cold": t1_2c,
                          "speedup_2_over_1": round(t1_2["goals_per_s"] / t1_1["goals_per_s"], 3),
                          "speedup_2_cold_over_1": round(t1_2c["goals_per_s"] / t1_1["goals_per_s"], 3),
                          "same_verdicts": _verdicts(d1) == _verdicts(d2) == _verdicts(d2w),
                          "verdicts": {r["id"]: r["reason"] for r in d1["results"]}}

    # -- 1,000-goal grid, reach mode ----------------------------------------------------------
    g1, dg1 = _timed(lambda: run_feasibility({**grid, "mode": "reach"}, planner=planner))
    out["grid_reach"] = {"workers_1": g1, "workers_2": g2, "speedup_2_over_1": round(g2["goals_per_s"] / g1["goals_per_s"], 3),
                         "same_verdicts": _verdicts(dg1) == _verdicts(dg2)}
    # the same kind of grid with full planning, on a 100-goal sample (5x5x4)
    sample = {"name": "grid100", "mode": "plan", "goals": [{"id": "g", "grid": {
        "frame": "wheelchair", "x": [0.0, 0.9, 5], "y": [-1.0, 0.0, 5], "z": [0.2, 1.3, 4 if not quick else 1]}}]}
    p1, _ = _timed(lambda: run_feasibility(sample, planner=planner))
    out["grid_plan_sample"] = {"workers_1": p1, "reach_over_plan_speed": round(g1["goals_per_s"] / p1["goals_per_s"], 1)}

    # -- service instances (fan-out) ------------------------------------------------------------
    out.update(service_figures(quick))
    return out


def service_figures(quick: bool = False) -> dict:
    out = {}
    counts = [1, 2] if quick else [1, 2, 3]
    for key, via_router in (("service_table1_plan", False), ("service_router_table1_plan", True)):
        try:
            out[key] = _service_runs(counts, via_router)
            base = out[key].get("instances_1", {}).get("goals_per_s")
            for v in out[key].values():
                if base and isinstance(v, dict) and "goals_per_s" in v:
                    v["speedup_over_1"] = round(v["goals_per_s"] / base, 3)
        except Exception as e:  # noqa: BLE001 - the local figures stand on their own
            out[key] = {"error": f"{type(e).__name__}: {e}"}
    return out


def _service_runs(counts, via_router: bool = False) -> dict:
    """Table 1 through n instances: each reached at its own endpoint, or all discovered through a zenoh router."""
    from clients.client import Client
    from planner.feasibility import run_feasibility
    from service.config import Keys
    from tests.service.procs import free_port, peer_to_router, service, wait_for, zenoh_router

    res = {}
    tmp = Path(tempfile.mkdtemp(prefix="bench-feas-"))
    for n in counts:
        ids = [f"bench{k}" for k in range(n)]
        with contextlib.ExitStack() as st:
            if via_router:
                router = st.enter_context(zenoh_router(tmp, free_port()))
                cfg = peer_to_router(tmp, router)
                opts = {"routers": [router]}
                eps: list[str] = []
            else:
                router, cfg, opts = None, None, {}
                eps = []
            for iid in ids:
                port = free_port()
                st.enter_context(service(tmp, port, factory="planner.api:Planner", instance_id=iid, config=cfg))
                eps.append(f"tcp/127.0.0.1:{port}")
            for iid, ep in zip(ids, eps):
                c = wait_for(lambda: Client(connect=router if via_router else ep, timeout_s=5), 60, ep, interval=0.3)
                try:
                    wait_for(lambda: c.request(Keys().instance(iid, "service/status"), None, 2.0)["workers"]["ready"] == 1,
                             120, iid, interval=0.3)
                finally:
                    c.close()
            service_eps = None if via_router else eps
            cold, doc0 = _timed(lambda: run_feasibility(None, service=service_eps, service_options=opts))  # scenes built
            r, doc = _timed(lambda: run_feasibility(None, service=service_eps, service_options=opts))
            r["answered_by"] = doc["summary"]["fanout"]["answered_by"]
            r["first_batch"] = {k: cold[k] for k in ("seconds", "goals_per_s")}
            res[f"instances_{n}"] = r
    return res


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "--service-only" in argv:
        import json

        from bench.common import RESULTS

        path = RESULTS / "feasibility.json"
        doc = json.loads(path.read_text()) if path.exists() else {}
        local_date = doc.get("local_figures_date") or doc.get("date")
        doc = {k: v for k, v in doc.items() if k not in ("name", "date", "machine", "local_figures_date")}
        if local_date:
            doc["local_figures_date"] = local_date  # the figures above the service ones are from that run
        doc.update(service_figures(quick="--quick" in argv))
        print("wrote", write_result("feasibility", doc))
        for k in ("service_table1_plan", "service_router_table1_plan"):
            print(k, {n: v.get("goals_per_s", v) for n, v in doc[k].items()} if "error" not in doc[k] else doc[k])
        return
    doc = run(quick="--quick" in argv)
    path = write_result("feasibility", doc)
    t, g = doc["table1_plan"], doc["grid_reach"]
    print(f"Table 1 (plan): {t['workers_1']['goals_per_s']:.2f} goals/s on 1 worker, {t['workers_2']['goals_per_s']:.2f} on 2 "
          f"(x{t['speedup_2_over_1']:.2f}); grid (reach): {g['workers_1']['goals_per_s']:.0f} goals/s on 1, "
          f"{g['workers_2']['goals_per_s']:.0f} on 2 (x{g['speedup_2_over_1']:.2f}); wrote {path}")
    print("service:", doc["service_table1_plan"])
    print("service via router:", doc["service_router_table1_plan"])


if __name__ == "__main__":
    main()
