"""Feasibility throughput: goals/s for the Table 1 set (full planning) and a 1,000-goal position grid
(reach mode: IK + collision + static torque, no path; plus a 100-goal plan-mode sample of the same
grid) on each engine -- this process, the local pool with 2 workers, and Dask (``--dask local``)
with 1 and 2 workers -- every ratio measured in this one run, on this machine. Writes
bench/results/feasibility.json.

Run: .venv/bin/python -m bench.bench_feasibility [--quick]
Pool and Dask figures are warm (workers and their Planners built beforehand; the cold start is
reported apart). ``overhead_ms_per_goal`` = (wall time - the goals' own judging time / workers) /
goals, per engine: what the engine costs per goal, measured within each batch.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench.common import write_result  # noqa: E402

GRID_1000 = {"name": "grid1000", "goals": [{"id": "g", "grid": {
    "frame": "wheelchair", "x": [0.0, 0.9, 10], "y": [-1.0, 0.0, 10], "z": [0.2, 1.3, 10]}}]}  # tool down


def _grid(n_side: int, mode: str) -> dict:
    return {"name": f"grid{n_side ** 3}", "mode": mode, "goals": [{"id": "g", "grid": {
        "frame": "wheelchair", "x": [0.2, 0.8, n_side], "y": [-0.8, -0.2, n_side], "z": [0.3, 1.1, n_side]}}]}


def _cpu_s() -> dict[int, float]:
    """CPU seconds (user + system) used so far by this process and each of its descendants (the
    pool's fork server and workers; the Dask workers; the scheduler and nannies run in here)."""
    import psutil

    me = psutil.Process()
    out = {}
    for p in [me, *me.children(recursive=True)]:
        try:
            out[p.pid] = sum(p.cpu_times()[:2])
        except psutil.Error:
            pass
    return out


def _timed(fn, workers: int = 1):
    """One timed batch; ``overhead_ms_per_goal`` = (wall time - the goals' own judging time spread
    over the workers) / goals: the engine's cost per goal (transport, scheduling, journal-free
    bookkeeping), measured within the batch, so load from other processes mostly cancels.
    ``cpu_ms_per_goal``: the CPU time this process and its descendants spent on the batch, per
    goal: what the engine costs in total, much less sensitive than wall time to other processes'
    load (a process that waits for a core uses no CPU)."""
    c0 = _cpu_s()
    t0 = time.perf_counter()
    doc = fn()
    dt = time.perf_counter() - t0
    cpu = sum(v - c0.get(pid, 0.0) for pid, v in _cpu_s().items())
    s = doc["summary"]
    judge_s = sum(r.get("ms", 0.0) for r in doc["results"]) / 1000.0  # an engine-made internal_error has no ms
    return {"goals": s["n"], "seconds": round(dt, 3), "goals_per_s": round(s["n"] / dt, 3), "feasible": s["feasible"],
            "by_reason": s["by_reason"], "judge_s": round(judge_s, 3),
            "overhead_ms_per_goal": round(1000 * (dt - judge_s / workers) / s["n"], 3),
            "cpu_ms_per_goal": round(1000 * cpu / s["n"], 2)}, doc


def _schedule_model(doc, workers: int = 2) -> dict:
    """What the order of the goals alone gives on ``workers`` free cores: the batch's makespan when
    each goal takes the time it took in this process (``ms``) and goes to the first free worker, in
    goal order and costliest first, as goals/s (no load from other processes, no engine overhead)."""
    import heapq

    ms = [r.get("ms", 0.0) for r in doc["results"]]

    def makespan(order):
        free = [0.0] * workers
        for t in order:
            heapq.heapreplace(free, free[0] + t)
        return max(free)

    n = len(ms)
    return {"one_worker_goals_per_s": round(1000 * n / sum(ms), 2),
            "goal_order_goals_per_s": round(1000 * n / makespan(ms), 2),
            "longest_first_goals_per_s": round(1000 * n / makespan(sorted(ms, reverse=True)), 2)}


def _verdicts(doc):
    return [(r["id"], r["feasible"], r["reason"]) for r in doc["results"]]


def run(quick: bool = False) -> dict:
    from planner.api import Planner
    from planner.feasibility import FeasibilityPool, run_feasibility
    from planner.feasibility.dask_runner import DaskEngine

    out: dict = {"notes": [
        "plan mode = full pipeline per goal (IK, OMPL, TOPP-RA, 250 Hz setpoints, verification)",
        "reach mode = IK + collision + static gravity torque at the goal only (no path); used for the 1,000-goal grid",
        "2 cores shared with six other engineers' test runs while this ran: absolute times and 2-worker scaling are noisy",
        "workers_2 = a warm FeasibilityPool (each worker prepared Table 1's ADLs at start; the batch goes longest first, by the times this pool measured in the batch before); workers_2_cold = run_feasibility(workers=2) as the CLI runs it (pool started for the batch); dask_N = a warm `--dask local` cluster of N worker processes (Planners built); "
        "dask_cold_start_s = starting that cluster and its Planners; every engine judged Table 1 once before the timed runs "
        "(scene collision worlds built)",
    ]}
    planner = Planner()
    grid = {**(GRID_1000 if not quick else _grid(5, "reach")), "mode": "reach"}
    run_feasibility({"goals": [{"id": "warm", "joints": [0.2, -0.4, -1.1, 0, 1.5, 0]}]}, planner=planner)  # warm caches

    # every engine judges Table 1 once before the timed run: the scenes' collision worlds are built
    # lazily in each worker, and that one-off cost is not what is compared here
    run_feasibility(None, planner=planner)
    t1_1, d1 = _timed(lambda: run_feasibility(None, planner=planner))
    g1, dg1 = _timed(lambda: run_feasibility(grid, planner=planner))
    # what `feasibility --workers 2` costs from cold: the pool's fork server, its two workers and
    # their first goal in each scene, within the batch
    t1_cold, _ = _timed(lambda: run_feasibility(None, workers=2), 2)
    t1_cold["cpu_ms_per_goal"] = None  # the pool's processes are gone before the count: not comparable
    with FeasibilityPool(2, prepare=True) as pool:  # each worker prepares Table 1's ADLs at start
        pool.warm()
        run_feasibility(None, pool=pool)
        t1_2, d2 = _timed(lambda: run_feasibility(None, pool=pool), 2)
        g2, dg2 = _timed(lambda: run_feasibility(grid, pool=pool), 2)
    dask_rows: dict = {}
    for n in (1, 2):
        t0 = time.perf_counter()
        with DaskEngine("local", workers=n) as engine:
            run_feasibility({"goals": [{"id": "warm", "joints": [0.2, -0.4, -1.1, 0, 1.5, 0]}], "mode": "reach"}, dask=engine)
            cold = round(time.perf_counter() - t0, 3)
            run_feasibility(None, dask=engine)
            t, dt = _timed(lambda: run_feasibility(None, dask=engine), n)
            g, dg = _timed(lambda: run_feasibility(grid, dask=engine), n)
            t["tasks"], g["tasks"] = dt["summary"]["dask"]["tasks"], dg["summary"]["dask"]["tasks"]
        dask_rows[n] = {"table1": (t, dt), "grid": (g, dg), "cold_start_s": cold}

    def engines(kind, local1, local2, d_local1, d_local2):
        dk1, dd1 = dask_rows[1][kind]
        dk2, dd2 = dask_rows[2][kind]
        return {"workers_1": local1, "workers_2": local2, "dask_1": dk1, "dask_2": dk2,
                "speedup_2_over_1": round(local2["goals_per_s"] / local1["goals_per_s"], 3),
                "dask_speedup_2_over_1": round(dk2["goals_per_s"] / dk1["goals_per_s"], 3),
                "overhead_ms_per_goal": {"local_1": local1["overhead_ms_per_goal"], "pool_2": local2["overhead_ms_per_goal"],
                                         "dask_1": dk1["overhead_ms_per_goal"], "dask_2": dk2["overhead_ms_per_goal"]},
                "cpu_ms_per_goal": {"local_1": local1["cpu_ms_per_goal"], "pool_2": local2["cpu_ms_per_goal"],
                                    "dask_1": dk1["cpu_ms_per_goal"], "dask_2": dk2["cpu_ms_per_goal"]},
                "same_verdicts": _verdicts(d_local1) == _verdicts(d_local2) == _verdicts(dd1) == _verdicts(dd2)}

    out["table1_plan"] = engines("table1", t1_1, t1_2, d1, d2)
    out["table1_plan"]["workers_2_cold"] = t1_cold
    out["table1_plan"]["schedule_model_2_workers"] = _schedule_model(d1)
    out["table1_plan"]["verdicts"] = {r["id"]: r["reason"] for r in d1["results"]}
    out["grid_reach"] = engines("grid", g1, g2, dg1, dg2)
    out["dask_cold_start_s"] = {"workers_1": dask_rows[1]["cold_start_s"], "workers_2": dask_rows[2]["cold_start_s"]}
    # the same kind of grid with full planning, on a 100-goal sample (5x5x4)
    sample = {"name": "grid100", "mode": "plan", "goals": [{"id": "g", "grid": {
        "frame": "wheelchair", "x": [0.0, 0.9, 5], "y": [-1.0, 0.0, 5], "z": [0.2, 1.3, 4 if not quick else 1]}}]}
    p1, _ = _timed(lambda: run_feasibility(sample, planner=planner))
    out["grid_plan_sample"] = {"workers_1": p1, "reach_over_plan_speed": round(g1["goals_per_s"] / p1["goals_per_s"], 1)}
    return out


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    doc = run(quick="--quick" in argv)
    path = write_result("feasibility", doc)
    for k in ("table1_plan", "grid_reach"):
        r = doc[k]
        print(f"{k}: local {r['workers_1']['goals_per_s']:.1f} / pool-2 {r['workers_2']['goals_per_s']:.1f} / "
              f"dask-1 {r['dask_1']['goals_per_s']:.1f} / dask-2 {r['dask_2']['goals_per_s']:.1f} goals/s; "
              f"overhead {r['overhead_ms_per_goal']} ms/goal; CPU {r['cpu_ms_per_goal']} ms/goal; same verdicts {r['same_verdicts']}")
    print("wrote", path)


if __name__ == "__main__":
    main()
