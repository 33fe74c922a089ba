"""Judging one job: the verdict, reason code and cause fields (docs/FEASIBILITY.md "Verdicts").

- ``plan`` mode: the full pipeline (``Planner.plan``): IK, OMPL path, TOPP-RA under torque limits,
  250 Hz setpoints, verification. ``reason`` is the planner's error code, ``detail`` its message,
  with the cause in fields taken from the error's structured facts (``bodies``, ``joint``,
  ``torque_nm`` / ``limit_nm`` / ``excess_nm``, ``out_of_reach_m``).
- ``reach`` mode: IK + collision + static gravity torque at the goal only (no path), about 2 ms a
  goal. A ``reach`` ok means "a collision-free, torque-feasible goal configuration exists", not "a
  path exists".

Workers (a local pool process, a Dask worker) get jobs as documents, in ``chunks``, and answer them
with ``judge_docs``.
"""

from __future__ import annotations

import math
import time

import numpy as np

from core.errors import AdlMotionError, ErrorCode, Infeasible

from ..adl_catalog import get_task
from ..goals import rank_configurations, resolve_pose
from ..payload import PayloadExcess, payload_excess
from ..wire import jsonable
from .goalset import Job

def explain(error: dict) -> dict:
    """The verdict's cause fields (docs/FEASIBILITY.md "Verdicts") from a planner error document's
    structured facts (``detail``; ``{"code", "message", "detail"?, "segment"?}``)."""
    code = error.get("code", "error")
    facts = error.get("detail") or {}
    out: dict = {}
    if code == "torque_limit" and "joint" in facts:
        if "needed_nm" in facts and "limit_nm" in facts:
            out.update(torque_cause(facts["joint"], facts["needed_nm"], facts["limit_nm"]))
        else:
            out["joint"] = f"joint{facts['joint']}"
    elif code in ("collision", "start_in_collision") and facts.get("bodies"):
        out["bodies"] = [sorted(facts["bodies"])]
        if "clearance_mm" in facts:
            out["clearance_mm"] = facts["clearance_mm"]
    elif code == "unreachable" and "out_of_reach_m" in facts:
        out.update(out_of_reach_m=facts["out_of_reach_m"], reach_side=facts["reach_side"])
    elif code == "payload_limit":
        for k in ("payload_kg", "rated_kg", "excess_kg"):
            if k in facts:
                out[k] = facts[k]
    if error.get("segment"):
        out["segment"] = error["segment"]
    return out


def torque_cause(joint: int, needed_nm: float, limit_nm: float) -> dict:
    """The torque cause fields of a verdict: joint ``jointN``, the torque it needs and its limit (N m)."""
    need, lim = float(needed_nm), float(limit_nm)
    return {"joint": f"joint{int(joint)}", "torque_nm": round(need, 3), "limit_nm": lim, "excess_nm": round(need - lim, 3),
            "excess_pct": round(100 * (need - lim) / lim, 1)}


def _payload_verdict(over: PayloadExcess) -> dict:
    return {"feasible": False, "reason": "payload_limit",
            "detail": f"payload {over.payload_kg:g} kg plus the {over.tool_kg:g} kg tool is {over.total_kg:g} kg at the flange, "
                      f"over the xArm6's rated {over.rated_kg:g} kg by {over.excess_kg:.3g} kg; lighten the object or use a stronger arm",
            "payload_kg": over.payload_kg, "tool_kg": over.tool_kg, "rated_kg": over.rated_kg, "excess_kg": round(over.excess_kg, 4)}


def evaluate(planner, job: Job) -> dict:
    """The verdict of one job with this process's ``Planner`` (never raises for a goal's content)."""
    t0 = time.perf_counter()
    base = job.result_meta()
    if job.kind == "adl":
        task = get_task(job.meta["adl"])
        base.update(table1_no=task.table1_no, paper_verdict=task.paper_verdict)
    try:
        over = payload_excess(planner.robot, float(job.request.get("payload_kg") or 0.0))
        if over is not None:
            out = _payload_verdict(over)
        elif job.mode == "reach":
            out = _evaluate_reach(planner, job)
        else:
            out = _evaluate_plan(planner, job)
    except AdlMotionError as e:
        err = e.to_dict()["error"]
        # A goal beyond a joint limit is refused as input by the planner: that is this goal's verdict.
        out = {"feasible": False, "reason": err["code"], "detail": err["message"], **explain(err)}
        if err["code"] not in ("joint_limits",):
            out["error"] = err
    except Exception as e:  # noqa: BLE001 - a planner fault is reported for this goal, the batch goes on
        out = {"feasible": False, "reason": "internal_error", "detail": f"{type(e).__name__}: {e} (a planner bug; report it)"}
    res = {**base, **out}
    # compared with the paper only under the paper's conditions: the ADL's own object, user and mount (a payload
    # given, even 0 kg, is another question than the paper's)
    if job.kind == "adl" and job.request.get("payload_kg") is None and "user_size" not in job.meta and "mount" not in job.meta:
        res["agrees_with_paper"] = res["feasible"] == (res["paper_verdict"] == "achieved")
    res["ms"] = round((time.perf_counter() - t0) * 1000, 1)
    return res


def judge_docs(planner, job_docs: list[dict]) -> list[dict]:
    """``evaluate`` for jobs sent as documents to a worker (a pool process or a Dask worker)."""
    return [jsonable(evaluate(planner, Job.from_dict(d))) for d in job_docs]


# Jobs per task, by mode: (the most, tasks wanted per worker). Reach-mode goals take 2 ms: alone,
# a task's overhead (0.1-1 ms) and a journal fsync (0.05-2 ms) would dominate. Plan-mode goals take
# 0.2 s: one per task keeps the load balanced, until a sweep is so large (10^6 goals on 160 workers,
# docs/FEASIBILITY.md) that one task and one fsync per goal would set the pace.
CHUNKING = {"reach": (64, 8), "plan": (8, 32)}


def chunks(todo: list[Job], workers: int) -> list[list[Job]]:
    """Runs of jobs of one mode, in chunks sized to the workers: about ``CHUNKING[mode][1]`` chunks
    per worker, at most ``CHUNKING[mode][0]`` jobs each (so a handful of plan-mode goals go one by one)."""
    size = {}
    for mode, (most, per_worker) in CHUNKING.items():
        size[mode] = max(1, min(most, sum(j.mode == mode for j in todo) // (per_worker * workers)))
    out: list[list[Job]] = []
    for j in todo:
        if out and out[-1][0].mode == j.mode and len(out[-1]) < size[j.mode]:
            out[-1].append(j)
        else:
            out.append([j])
    return out


def _evaluate_plan(planner, job: Job) -> dict:
    res = planner.plan(dict(job.request))
    if not res.ok:
        err = res.error or {"code": "error", "message": "planning failed"}
        out = {"feasible": False, "reason": err["code"], "detail": err.get("message", ""), **explain(err)}
        if res.failure is not None and res.failure.code == ErrorCode.PAYLOAD_LIMIT:  # an ADL's own object (hold_heavy)
            out.update(_payload_verdict(payload_excess(planner.robot, float(res.failure.facts["payload_kg"]))))
        return out
    s = res.summary()
    lim = np.asarray(planner.robot.limits.torque)
    peak = np.asarray(s["peak_torque_nm"])
    j = int(np.argmax(peak / lim))
    return {"feasible": True, "reason": "ok",
            "detail": f"planned and verified: {s['duration_s']:.2f} s, {s['n_setpoints']} setpoints; peak torque joint{j + 1} "
                      f"{peak[j]:.1f} of {lim[j]:.0f} N m; min clearance {1000 * (s['min_clearance_m'] or 0):.0f} mm",
            "plan_id": res.plan_id, "duration_s": s["duration_s"], "peak_torque_nm": s["peak_torque_nm"],
            "energy_j": s["energy_j"], "min_clearance_m": s["min_clearance_m"], "goal_error_m": s["goal_error_m"],
            "planning_ms": s["timing_ms"].get("total"), **{k: s[k] for k in ("variant", "caveat") if k in s}}


def _evaluate_reach(planner, job: Job) -> dict:
    """IK + collision + static torque at the goal (no path)."""
    goals = planner.request_goals(dict(job.request))
    pipe, start = goals.pipeline, goals.start
    if goals.request.adl is not None:  # a task's pose goals, each with its segment's carried objects
        checks = [(g.label, pipe.segment_checker(g), g.tcp_pose, None, g.payload_kg) for g in goals.segments if g.tcp_pose is not None]
    else:
        checks = [(g.label, pipe.checker, g.tcp_pose, g.joints, g.payload_kg) for g in goals.segments]
    lim = np.asarray(planner.robot.limits.torque)
    worst_ratio, worst = 0.0, None
    for label, checker, T, q, pl in checks:
        try:
            cands = resolve_pose(planner.iksolver, checker, T, start, label) if T is not None else rank_configurations(checker, [q], start, label)
        except Infeasible as e:
            err = e.failure.at(segment=label).to_dict()["error"]
            return {"feasible": False, "reason": err["code"], "detail": err["message"], **explain(err)}
        dyn = pipe.dynamics_for(pl)  # the worker's one Dynamics per payload
        best, best_ratio = None, math.inf
        for c in cands.configurations:
            g = np.abs(dyn.gravity(c))
            r = float(np.max(g / lim))
            if r < best_ratio:
                best, best_ratio = (c, g), r
        if best_ratio > 1.0:
            c, g = best
            j = int(np.argmax(g / lim))
            return {"feasible": False, "reason": "torque_limit", "segment": label, **torque_cause(j + 1, g[j], lim[j]),
                    "detail": f"{label}: holding {pl:g} kg still needs {g[j]:.1f} N m at joint{j + 1} in the best of "
                              f"{len(cands.configurations)} collision-free goal configurations, {g[j] - lim[j]:.1f} N m over its {lim[j]:.0f} N m limit"}
        if best_ratio > worst_ratio:
            worst_ratio, worst = best_ratio, best
        start = cands.best
    return {"feasible": True, "reason": "ok",
            "detail": f"{len(checks)} goal pose(s) reachable collision-free; static torque at most {100 * worst_ratio:.0f}% of a joint's limit "
                      "(reach mode: no path planned)",
            "goal_joints": [round(float(v), 5) for v in start], "static_torque_ratio": round(worst_ratio, 4), **goals.task_facts}

