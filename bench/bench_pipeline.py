"""End-to-end planning time (request -> verified 250 Hz setpoints) per ADL and per stage.

Targets (issue 13), warm process, the six ADLs the paper found feasible x the seeds: whole-ADL plan
median <= 100 ms, p95 <= 200 ms; free-space segment median <= 25 ms, p95 <= 100 ms; 100 % success.
Also: how stage times grow with path length. ``python -m bench.bench_pipeline [seeds]``.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402

STAGES = ("ik", "path", "parameterize", "setpoints", "verify", "total")


def _pct(x, p):
    return float(np.percentile(np.asarray(x), p)) if len(x) else None


def _growth(rows):
    """Median stage ms per segment, binned by the number of setpoints (how stages scale with length)."""
    out = {}
    for lo, hi in ((0, 500), (500, 1000), (1000, 2000), (2000, 10**9)):
        sel = [r for r in rows if lo <= r["n_setpoints"] < hi]
        if sel:
            out[f"{lo}-{hi if hi < 10**9 else 'inf'} setpoints"] = {
                "n": len(sel), **{k: _pct([r[k] for r in sel], 50) for k in STAGES[:-1]}}
    return out


def _choose(planner, request: dict, before) -> None:
    """``planner``'s pipeline for the scene of ``request`` built (by planning it once), with the options as
    they were before (``before(options)``; None: the defaults)."""
    pipe = planner.pipeline(planner.plan({**request, "seed": 10**6}).scene)
    if before is not None:
        pipe.options = before(pipe.options)


def planning_choice(before, seeds: int = 5, requests: tuple[dict, ...] | None = None) -> dict:
    """A planning choice of this round, before (``before(options)``: the pipeline's options as they
    were) and now (the defaults), on ``requests`` (default: the six paper ADLs) x ``seeds``, interleaved
    in one process: success, summed trajectory duration and parameterize time (the ratio is the
    comparison, not the ms)."""
    from planner.adl_catalog import FEASIBLE_IN_PAPER
    from planner.api import Planner

    choices = ("before", "now")
    planners = {k: Planner() for k in choices}
    rows = {k: [] for k in choices}
    for request in requests or tuple({"adl": adl} for adl in FEASIBLE_IN_PAPER):
        for k in choices:
            _choose(planners[k], request, before if k == "before" else None)
        for seed in range(seeds):
            for k in choices:
                res = planners[k].plan({**request, "seed": seed})
                rows[k].append((res.ok, res.stream.duration if res.ok else 0.0, res.timing_ms.get("parameterize", 0.0)))
    out = {k: {"success": sum(r[0] for r in v) / len(v), "duration_sum_s": sum(r[1] for r in v),
               "parameterize_median_ms": _pct([r[2] for r in v], 50)} for k, v in rows.items()}
    out["seeds"], out["n"] = seeds, len(rows["now"])
    out["parameterize_ratio_now_over_before"] = sum(r[2] for r in rows["now"]) / max(sum(r[2] for r in rows["before"]), 1e-9)
    return out


def joint_goal_choice(before, n: int = 20) -> dict:
    """The same comparison on ``n`` random collision-free joint goals from HOME in the default scene
    (fixed seed; free moves, OMPL where the straight move collides): success and summed durations."""
    from planner.api import Planner
    from planner.collision import CollisionChecker
    from planner.robot_model import RobotModel

    rng = np.random.default_rng(7)
    checker = CollisionChecker("default")
    lim = RobotModel.default().limits
    lo, hi = np.maximum(lim.lower, -2.5), np.minimum(lim.upper, 2.5)
    goals = []
    while len(goals) < n:
        q = rng.uniform(lo, hi)
        if checker.is_valid(q):
            goals.append(q.tolist())
    out = {"n": n}
    for k in ("before", "now"):
        planner = Planner()
        if k == "before":
            _choose(planner, {"joints": goals[0]}, before)
        res = [planner.plan({"joints": g, "seed": i}) for i, g in enumerate(goals)]
        out[k] = {"success": sum(r.ok for r in res) / n, "duration_sum_s": sum(r.stream.duration for r in res if r.ok)}
    return out


def gridpoint_choice(seeds: int = 5) -> dict:
    """Blend gridpoints: before, every blend 8 gridpoints; now, one per 0.1 rad of corner angle."""
    from dataclasses import replace

    return planning_choice(lambda o: replace(o, path=replace(o.path, blend_turn_per_gridpoint_rad=0.0)), seeds)


def smoothing_choice(seeds: int = 5) -> dict:
    """The time law's box filter: before, w = 2 max(a_i / j_i) (a reversal of the acceleration limit
    makes the whole jerk limit); now, ``smoothing_jerk_fraction`` 0.84 of it (w = 0.238 s)."""
    from dataclasses import replace

    def before(o):
        return replace(o, smoothing_jerk_fraction=1.0)

    return {**planning_choice(before, seeds), "joint_goals": joint_goal_choice(before)}


# the assistance ADLs the demo executes beside the paper's six, asked as the demo asks them (hold_heavy at 2 kg)
ASSISTANCE_ADLS = ("feed", "phone_ear", "hold_heavy")


def cartesian_shape_choice(seeds: int = 5) -> dict:
    """A Cartesian segment's IK chain: before, blended corner by corner; now, a cubic spline within the
    same deviation bound (planner/path_geometry.py)."""
    from dataclasses import replace

    from clients.demo import DEMO_REQUESTS

    def before(o):
        return replace(o, path=replace(o.path, cartesian_shape="blend"))

    assistance = tuple({"adl": a, **DEMO_REQUESTS.get(a, {})} for a in ASSISTANCE_ADLS)
    return {**planning_choice(before, seeds), "assistance": planning_choice(before, seeds, assistance),
            "joint_goals": joint_goal_choice(before)}


def run(seeds: int = 50) -> dict:
    from planner.adl_catalog import FEASIBLE_IN_PAPER
    from planner.api import Planner

    planner = Planner()
    per_adl = {}
    free_seg_ms, free_stage = [], []
    growth = []
    all_totals, all_stage = [], {k: [] for k in STAGES}
    for adl in FEASIBLE_IN_PAPER:
        totals, fails, stage = [], 0, {k: [] for k in STAGES}
        for seed in range(seeds):
            t0 = time.perf_counter()
            res = planner.plan({"adl": adl, "seed": seed})
            wall = (time.perf_counter() - t0) * 1000
            if not res.ok:
                fails += 1
                continue
            totals.append(wall)
            all_totals.append(wall)
            for k in STAGES:
                stage[k].append(res.timing_ms.get(k, 0.0))
                all_stage[k].append(res.timing_ms.get(k, 0.0))
            for s in res.segments:
                seg_ms = sum(s.timing_ms.values())
                if s.goal.kind == "free":
                    free_seg_ms.append(seg_ms)
                    free_stage.append(dict(s.timing_ms))
                growth.append({"kind": s.path.kind, "path_rad": float(s.path.length_rad), "duration_s": float(s.stream.duration),
                               "n_setpoints": len(s.stream), **{k: round(v, 2) for k, v in s.timing_ms.items()}})
        per_adl[adl] = {
            "success": (seeds - fails) / seeds,
            "median_ms": _pct(totals, 50), "p95_ms": _pct(totals, 95), "max_ms": _pct(totals, 100),
            "stage_median_ms": {k: _pct(v, 50) for k, v in stage.items()},
        }
        print(adl, per_adl[adl], flush=True)
    return {
        "seeds": seeds,
        "per_adl": per_adl,
        "plan_median_ms": _pct(all_totals, 50),
        "plan_p95_ms": _pct(all_totals, 95),
        "stage_median_ms": {k: _pct(v, 50) for k, v in all_stage.items()},
        "free_segment_median_ms": _pct(free_seg_ms, 50),
        "free_segment_p95_ms": _pct(free_seg_ms, 95),
        "free_segment_stage_median_ms": {k: _pct([d[k] for d in free_stage], 50) for k in STAGES[:-1]},
        "growth_by_setpoints": _growth(growth),
        "targets": {"plan_median_ms": 100, "plan_p95_ms": 200, "segment_median_ms": 25, "segment_p95_ms": 100, "success": 1.0},
        "gridpoint_choice": gridpoint_choice(min(seeds, 5)),
        "smoothing_choice": smoothing_choice(min(seeds, 5)),
        "cartesian_shape_choice": cartesian_shape_choice(min(seeds, 5)),
    }


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    res = run(n)
    print(write_result("pipeline", res))
