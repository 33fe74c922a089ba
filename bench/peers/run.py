"""`make bench-peers`: ours vs mplib vs pyroboplan on bench/peers/problems.json, side by side.

Each system runs in its own warm worker process (ours in .venv, each peer in its .venv-peers
environment) and answers JSON lines (bench/peers/protocol.py). Per repetition and problem the
three systems run one after the other, in an order rotated every problem (ABC, BCA, CAB, ...), so
a slow phase of the shared machine hits all of them alike. Only the planner call is timed, inside
the worker. Every returned trajectory, sampled at 4 ms, is then checked here by OUR
CollisionChecker (every sample, margins included): a colliding result counts as a failure.

Writes bench/results/peers.json (with a "summary_md" section that bench/report.py prints
verbatim), docs/figures/peers_planning_time.png and regenerates docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import machine, write_result
from bench.peers.world import write_world
from core.poses import Pose
from planner.collision import AttachedObject, CollisionChecker
from planner.robot_model import RobotModel

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
BUILD = HERE / "build"
FIG = ROOT / "docs" / "figures" / "peers_planning_time.png"
SYSTEMS = ("ours", "mplib", "pyroboplan")
GOAL_TOL_RAD = 1e-3


class Worker:
    def __init__(self, name: str, argv: list[str], meta: Path, log: Path):
        env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
        self.name = name
        self.log = open(log, "w")
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log, text=True,
                                     cwd=ROOT, env=env, bufsize=1)
        self.info = self.call({"cmd": "init", "meta": str(meta)})["info"]

    def call(self, req: dict) -> dict:
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker {self.name} died (see {self.log.name})")
        return json.loads(line)

    def close(self):
        try:
            self.call({"cmd": "quit"})
        except (RuntimeError, BrokenPipeError, OSError):
            pass
        self.proc.wait(timeout=30)
        self.log.close()


class Judge:
    """Our checker on every 4 ms sample of any system's result."""

    def __init__(self):
        self.robot = RobotModel.default()
        self.lim = self.robot.limits.arrays()
        self._checkers: dict[tuple, CollisionChecker] = {}

    def checker(self, prob: dict) -> CollisionChecker:
        att = prob.get("attached")
        key = (prob["scene"], json.dumps(att, sort_keys=True), json.dumps(prob.get("allow") or []))
        if key not in self._checkers:
            base = CollisionChecker(prob["scene"], self.robot)
            if att is None and not prob.get("allow"):
                self._checkers[key] = base
            else:
                objs = () if att is None else (AttachedObject(att["name"], att["shape"], tuple(att["size"]),
                                                              Pose.from_dict(att["pose"]), att["margin_m"]),)
                self._checkers[key] = CollisionChecker(base.scene, self.robot, attached=objs,
                                                       allow=tuple(tuple(x) for x in prob.get("allow") or []))
        return self._checkers[key]

    def judge(self, prob: dict, rep: dict) -> dict:
        out = {"returned": bool(rep.get("ok")), "plan_time_s": rep.get("plan_time_s"), "error": rep.get("error")}
        if not rep.get("ok"):
            out["success"] = False
            out["failure"] = "no_result"
            return out
        ck = self.checker(prob)
        t = np.asarray(rep["t"], float)
        Q = np.asarray(rep["q"], float)
        valid = ck.states_valid(Q)
        clear = ck.clearances(Q)
        k = int(np.argmin(clear))
        worst = ck.check(Q[k])
        dt = np.diff(t)
        # finite differences on the regular 4 ms steps (pyroboplan appends the end time as a last,
        # much shorter step; a difference over it says nothing about the motion)
        reg = dt > 0.5 * dt.max() if len(dt) else np.zeros(0, bool)
        qd_all = np.diff(Q, axis=0) / np.maximum(dt, 1e-12)[:, None]
        qd = qd_all[reg]
        both = reg[1:] & reg[:-1]
        qdd = (np.diff(qd_all, axis=0) / dt[1:, None])[both] if len(qd_all) > 1 else np.zeros((0, 6))
        goal_err = float(np.max(np.abs(Q[-1] - np.asarray(prob["goal"]))))
        start_err = float(np.max(np.abs(Q[0] - np.asarray(prob["start"]))))
        in_limits = bool(np.all(Q >= self.lim["lower"] - 1e-9) and np.all(Q <= self.lim["upper"] + 1e-9))
        n_bad = int((~valid).sum())
        out.update(
            n_samples=int(len(Q)), max_dt_s=float(dt.max()) if len(dt) else 0.0,
            duration_s=float(t[-1] - t[0]), path_length_rad=float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum()),
            min_clearance_m=float(clear[k]), closest=list(worst.closest), closest_distance_m=float(worst.distance_m),
            colliding_samples=n_bad, penetrating=bool(worst.distance_m < 0),
            goal_error_rad=goal_err, start_error_rad=start_err, within_joint_limits=in_limits,
            max_velocity_ratio=float(np.max(np.abs(qd) / self.lim["velocity"])) if len(qd) else 0.0,
            max_acceleration_ratio=float(np.max(np.abs(qdd) / self.lim["acceleration"])) if len(qdd) else 0.0,
        )
        # was the polyline the peer planned (before its time parameterization) itself free?
        for key in ("path", "raw_path"):
            W = np.asarray(rep.get(key) or [], float)
            if len(W) >= 2:
                out[f"{key}_edges_free"] = bool(all(ck.motion_valid(a, b) for a, b in zip(W[:-1], W[1:])))
                out[f"{key}_waypoints"] = int(len(W))
        for key in ("stage_s", "timing_ms", "verification", "own_checker_colliding_samples", "path_kind"):
            if key in rep:
                out[key] = rep[key]
        fail = None
        if n_bad:
            fail = "collision"
        elif goal_err > GOAL_TOL_RAD or start_err > GOAL_TOL_RAD:
            fail = "goal_not_reached"
        elif not in_limits:
            fail = "joint_limits"
        elif "verification" in rep and not rep["verification"]["ok"]:
            fail = "verification"
        out["success"] = fail is None
        out["failure"] = fail
        return out


def pct(xs, p):
    xs = [x for x in xs if x is not None]
    return float(np.percentile(xs, p)) if xs else None


def summarize(runs: list[dict], systems, problems) -> dict:
    by = {s: [r for r in runs if r["system"] == s] for s in systems}
    summ = {}
    for s, rs in by.items():
        ok = [r for r in rs if r["success"]]
        returned = [r for r in rs if r["returned"]]
        summ[s] = {
            "runs": len(rs), "success": len(ok), "success_rate": len(ok) / len(rs) if rs else 0.0,
            "returned": len(returned),
            "colliding_results": sum(1 for r in returned if r.get("failure") == "collision"),
            "penetrating_results": sum(1 for r in returned if r.get("penetrating")),
            "goal_not_reached": sum(1 for r in returned if r.get("failure") == "goal_not_reached"),
            "outside_joint_limits": sum(1 for r in returned if r.get("failure") == "joint_limits"),
            "no_result": sum(1 for r in rs if r["failure"] == "no_result"),
            "plan_time_s": {"median": pct([r["plan_time_s"] for r in rs], 50), "p95": pct([r["plan_time_s"] for r in rs], 95),
                            "max": max((r["plan_time_s"] or 0.0) for r in rs) if rs else None},
            "plan_time_success_s": {"median": pct([r["plan_time_s"] for r in ok], 50), "p95": pct([r["plan_time_s"] for r in ok], 95)},
            "duration_s_median": pct([r["duration_s"] for r in ok], 50),
            "path_length_rad_median": pct([r["path_length_rad"] for r in ok], 50),
            "min_clearance_m": {"median": pct([r["min_clearance_m"] for r in ok], 50),
                                "min": min((r["min_clearance_m"] for r in ok), default=None),
                                "min_over_returned": min((r["min_clearance_m"] for r in returned), default=None)},
            "max_velocity_ratio": max((r["max_velocity_ratio"] for r in ok), default=None),
            "max_acceleration_ratio": max((r["max_acceleration_ratio"] for r in ok), default=None),
        }
        own = [r.get("own_checker_colliding_samples") for r in returned if r.get("own_checker_colliding_samples") is not None]
        if own:
            summ[s]["results_its_own_checker_flags"] = sum(1 for x in own if x > 0)
        pe = [r for r in returned if r.get("failure") == "collision" and "path_edges_free" in r]
        if pe:
            summ[s]["colliding_with_free_polyline"] = sum(1 for r in pe if r["path_edges_free"])
        if "raw_path_edges_free" in (returned[0] if returned else {}):
            summ[s]["raw_path_colliding"] = sum(1 for r in returned if not r.get("raw_path_edges_free", True))
            summ[s]["shortcut_path_colliding"] = sum(1 for r in returned if not r.get("path_edges_free", True))
        stages = {}
        for r in rs:
            if "timing_ms" in r:
                for k, v in r["timing_ms"].items():
                    stages.setdefault(k, []).append(v / 1000.0)
            elif "stage_s" in r:
                for k, v in r["stage_s"].items():
                    stages.setdefault(k, []).append(v)
        summ[s]["stage_median_s"] = {k: pct(v, 50) for k, v in stages.items()}
        summ[s]["stage_mean_s"] = {k: float(np.mean(v)) for k, v in stages.items()}
        if s == "ours":
            ver = [r["verification"] for r in ok if "verification" in r]
            summ[s]["torque_verified"] = sum(1 for v in ver if v["ok"])
            summ[s]["max_torque_ratio"] = max((v["max_torque_ratio"] for v in ver), default=None)
            summ[s]["path_kinds"] = {k: sum(1 for r in ok if r.get("path_kind") == k) for k in ("direct", "free")}
    # paired comparisons: same problem and repetition, both succeeded
    pairs = {}
    key = lambda r: (r["problem"], r["rep"])  # noqa: E731
    ours = {key(r): r for r in by.get("ours", []) if r["success"]}
    for s in systems:
        if s == "ours":
            continue
        both = [(ours[key(r)], r) for r in by[s] if r["success"] and key(r) in ours]
        def ratio(f):
            vals = [f(a) / f(b) for a, b in both if f(b) and f(b) > 0]
            return float(np.median(vals)) if vals else None
        pairs[s] = {"n": len(both),
                    "plan_time_ratio_median": ratio(lambda r: r["plan_time_s"]),
                    "duration_ratio_median": ratio(lambda r: r["duration_s"]),
                    "path_length_ratio_median": ratio(lambda r: r["path_length_rad"]),
                    "ours_duration_median_s": pct([a["duration_s"] for a, _ in both], 50),
                    "peer_duration_median_s": pct([b["duration_s"] for _, b in both], 50),
                    "ours_length_median_rad": pct([a["path_length_rad"] for a, _ in both], 50),
                    "peer_length_median_rad": pct([b["path_length_rad"] for _, b in both], 50)}
    # per-problem-class success (detour needed or not)
    cls = {}
    pinfo = {p["id"]: p for p in problems}
    for s in systems:
        for free in (True, False):
            rs = [r for r in by[s] if pinfo[r["problem"]]["straight_line_free"] == free]
            cls.setdefault(s, {})["straight_line_free" if free else "detour_needed"] = {
                "runs": len(rs), "success": sum(1 for r in rs if r["success"]),
                "plan_time_median_s": pct([r["plan_time_s"] for r in rs], 50)}
    return {"systems": summ, "paired": pairs, "by_class": cls}


def _f(v, unit="", nd=3):
    if v is None:
        return "–"
    if unit == "ms":
        return f"{v * 1000:.0f} ms" if v * 1000 >= 10 else f"{v * 1000:.1f} ms"
    if unit == "%":
        return f"{100 * v:.0f} %"
    if unit == "mm":
        return f"{v * 1000:.0f} mm"
    return f"{v:.{nd}g}{unit}"


def _ratio(a, b):
    return f"{a / b:.2f}" if a is not None and b not in (None, 0) else "–"


def markdown(res: dict, cfg: dict, info: dict) -> str:
    S, P, C = res["systems"], res["paired"], res["by_class"]
    peers = [s for s in S if s != "ours"]
    o = S["ours"]
    L = []
    L.append(f"Produced by `make bench-peers` ({cfg['command']}): {cfg['n_problems']} problems × {cfg['reps']} repetitions per system, "
             f"planning budget {cfg['budget_s']:g} s each, systems alternated per problem (rotated order), warm worker process per "
             f"system, only the planner call timed. Whole run: {cfg['wall_s']:.0f} s (plus environment set-up on a fresh clone). "
             f"Versions: mplib {info['mplib'].get('mplib')} (numpy {info['mplib'].get('numpy')}), pyroboplan "
             f"{info['pyroboplan'].get('pyroboplan')} (pin {info['pyroboplan'].get('pin')}, numpy {info['pyroboplan'].get('numpy')}).")
    L.append("")
    L.append("Same robot (our `export_urdf(limit_wide_joints_to_pi=True)` + an SRDF disabling the self pairs our ACM skips), same "
             "world (our `Scene.export('base')`, every body grown by its `margin_m` in the peer's own collision world), same problems "
             "(`bench/peers/problems.json`, from `bench/peers/make_problems.py`), same joint velocity (180°/s) and acceleration "
             "(5 rad/s²) limits handed to every time parameterization. A result succeeds only when OUR CollisionChecker finds every "
             "4 ms sample of it valid (margins included), it starts at the start and ends within 1 mrad of the goal.")
    L.append("")
    L.append("What each timed call does: **ours** `Planner.plan` = goal check, OMPL RRTConnect (+ direct move when free) and "
             "shortcutting, TOPP-RA with torque and near-user speed limits, ruckig 250 Hz setpoints, verification of every setpoint; "
             "**mplib** `Planner.plan_qpos` = OMPL RRTConnect (range 0.1, its default) + simplify + TOPP-RA (velocity, "
             "acceleration), sampled at 4 ms; **pyroboplan** `RRTPlanner.plan` (RRT-Connect, bidirectional, step 0.5 rad, "
             "collision resolution 0.05 rad, its default) + `shortcut_path` + `TrapezoidalVelocityTrajectory` sampled at 4 ms.")
    L.append("")
    L.append("### Success (counted by our checker on every 4 ms sample)")
    L.append("")
    L.append("| system | success | returned a result | of which collide (our checker) | penetrate (distance < 0) | leave the joint limits | missed goal | no result |")
    L.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for s, v in S.items():
        L.append(f"| {s} | {v['success']}/{v['runs']} ({_f(v['success_rate'], '%')}) | {v['returned']} | {v['colliding_results']} | "
                 f"{v['penetrating_results']} | {v.get('outside_joint_limits', 0)} | {v['goal_not_reached']} | {v['no_result']} |")
    L.append("")
    L.append("| system | straight joint move free: success | detour needed: success |")
    L.append("| --- | --- | --- |")
    for s in S:
        a, b = C[s]["straight_line_free"], C[s]["detour_needed"]
        L.append(f"| {s} | {a['success']}/{a['runs']} | {b['success']}/{b['runs']} |")
    L.append("")
    L.append("Ratio ours/peer of success rate: " + ", ".join(
        f"{p} {_ratio(o['success_rate'], S[p]['success_rate'])}" for p in peers) + ".")
    L.append("")
    L.append("### Planning time (wall time of the planner call, every run, failures included)")
    L.append("")
    L.append("| system | median | p95 | max | median, successful runs | ratio ours/peer (median) | paired median of per-run ratios |")
    L.append("| --- | --- | --- | --- | --- | --- | --- |")
    for s, v in S.items():
        pt = v["plan_time_s"]
        r = "–" if s == "ours" else _ratio(o["plan_time_s"]["median"], pt["median"])
        pr = "–" if s == "ours" else (f"{P[s]['plan_time_ratio_median']:.2f} (n={P[s]['n']})" if P[s]["plan_time_ratio_median"] else "–")
        L.append(f"| {s} | {_f(pt['median'], 'ms')} | {_f(pt['p95'], 'ms')} | {_f(pt['max'], 'ms')} | "
                 f"{_f(v['plan_time_success_s']['median'], 'ms')} | {r} | {pr} |")
    L.append("")
    L.append("![planning time distributions](figures/peers_planning_time.png)")
    L.append("")
    L.append("### Trajectory duration and joint-space path length (4 ms samples; paired: runs where both succeeded)")
    L.append("")
    L.append("| peer | pairs | duration ours / peer (medians) | ratio (median of per-run ratios) | path length ours / peer (medians) | ratio |")
    L.append("| --- | --- | --- | --- | --- | --- |")
    for p in peers:
        q = P[p]
        L.append(f"| {p} | {q['n']} | {_f(q['ours_duration_median_s'], ' s')} / {_f(q['peer_duration_median_s'], ' s')} | "
                 f"{_f(q['duration_ratio_median'])} | {_f(q['ours_length_median_rad'], ' rad')} / {_f(q['peer_length_median_rad'], ' rad')} | "
                 f"{_f(q['path_length_ratio_median'])} |")
    L.append("")
    L.append("Our durations are longer by design where they are: TOPP-RA also enforces the joint torques with the payload, the "
             "0.15/0.25 m/s near-user TCP speed limits and a jerk-limited 250 Hz follower that starts and ends at rest; the peers "
             "enforce only joint velocity and acceleration (mplib's TOPP at its gridpoints, pyroboplan per straight segment, "
             "stopping at every waypoint).")
    L.append("")
    L.append("### Minimum clearance along successful results (our checker, signed, margins subtracted)")
    L.append("")
    L.append("| system | median of per-run minimum | worst successful | worst of any returned result | max velocity / limit | max acceleration / limit |")
    L.append("| --- | --- | --- | --- | --- | --- |")
    for s, v in S.items():
        mc = v["min_clearance_m"]
        L.append(f"| {s} | {_f(mc['median'], 'mm')} | {_f(mc['min'], 'mm')} | {_f(mc['min_over_returned'], 'mm')} | "
                 f"{_f(v['max_velocity_ratio'])} | {_f(v['max_acceleration_ratio'])} |")
    L.append("")
    L.append(f"Ours, torque verification: {o.get('torque_verified')}/{o['success']} successful results verified on every setpoint "
             f"(peak joint torque / limit {_f(o.get('max_torque_ratio'))}); {o.get('path_kinds', {}).get('direct', 0)} were the "
             f"direct joint move, {o.get('path_kinds', {}).get('free', 0)} OMPL detours. The peers do not check torque.")
    L.append("")
    L.append("### Where the time goes (per-stage, median per call)")
    L.append("")
    L.append("| system | stages (median) |")
    L.append("| --- | --- |")
    for s, v in S.items():
        st = ", ".join(f"{k} {_f(x, 'ms')}" for k, x in v["stage_median_s"].items() if x is not None)
        L.append(f"| {s} | {st} |")
    L.append("")
    m = S.get("mplib")
    if m and o["plan_time_s"]["median"] and m["plan_time_s"]["median"]:
        os_, ms_ = o["stage_median_s"], m["stage_median_s"]
        rest = sum(os_.get(k) or 0.0 for k in ("parameterize", "setpoints", "verify"))
        verdict = "slower" if o["plan_time_s"]["median"] > m["plan_time_s"]["median"] else "faster"
        ratio = o["plan_time_s"]["median"] / m["plan_time_s"]["median"]
        L.append(f"Ours vs mplib: our median call is {verdict} ({_f(o['plan_time_s']['median'], 'ms')} vs "
                 f"{_f(m['plan_time_s']['median'], 'ms')}, ratio {ratio:.2f}; target: at most 0.5). Our path stage is "
                 f"{_f(os_.get('path'), 'ms')} (OMPL + our compiled motion checks + shortcutting) against mplib's "
                 f"{_f(ms_.get('path'), 'ms')} (OMPL + simplify, coarse edge checks). Beside it we run stages mplib does not have: "
                 f"TOPP-RA with torque and near-user speed constraints ({_f(os_.get('parameterize'), 'ms')}), ruckig "
                 f"setpoints ({_f(os_.get('setpoints'), 'ms')}) and the verification of every 4 ms setpoint "
                 f"({_f(os_.get('verify'), 'ms')}), together {_f(rest, 'ms')} per median call. mplib's 'success' includes results "
                 "our checker rejects; counting only checked results, its successful-run median is the fairer bar.")
        L.append("")
    return "\n".join(L)


def plot(runs, systems, budget_s):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    FIG.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.2))
    bins = np.logspace(math.log10(0.003), math.log10(max(budget_s * 4, 1.0)), 45)
    for s, c in zip(systems, ("tab:green", "tab:blue", "tab:orange")):
        ok = [r["plan_time_s"] for r in runs if r["system"] == s and r["success"]]
        bad = [r["plan_time_s"] for r in runs if r["system"] == s and not r["success"] and r["plan_time_s"]]
        ax.hist(ok, bins=bins, histtype="step", lw=2, color=c, label=f"{s}: success ({len(ok)})")
        if bad:
            ax.hist(bad, bins=bins, histtype="stepfilled", alpha=0.25, color=c, label=f"{s}: failed or colliding ({len(bad)})")
    ax.axvline(budget_s, color="k", ls=":", lw=1, label=f"budget {budget_s:g} s")
    ax.set_xscale("log")
    ax.set_xlabel("planning time per call (s, log)")
    ax.set_ylabel("runs")
    ax.set_title("Planning time, same problems, robot, world and limits")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIG, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="ours vs mplib vs pyroboplan")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--budget", type=float, default=1.0, help="planning time budget per call, s (all systems)")
    ap.add_argument("--limit", type=int, default=0, help="only the first N problems (smoke runs)")
    ap.add_argument("--peers-venv", type=Path, default=ROOT / ".venv-peers")
    ap.add_argument("--systems", default=",".join(SYSTEMS))
    ap.add_argument("--no-report", action="store_true", help="do not write results, figure or docs")
    ap.add_argument("--report-only", action="store_true", help="rebuild report, figure and docs from bench/results/peers.json")
    args = ap.parse_args(argv)
    t_wall = time.perf_counter()
    doc = json.loads((HERE / "problems.json").read_text())
    if args.report_only:
        old = json.loads((ROOT / "bench" / "results" / "peers.json").read_text())
        return _report(old["runs"], tuple(old["config"]["systems"]), doc["problems"], old["config"], old["workers"], old)
    problems = doc["problems"][: args.limit or None]
    systems = tuple(s for s in args.systems.split(",") if s)
    meta = write_world(BUILD, sorted({p["scene"] for p in problems}))
    argv_of = {
        "ours": [sys.executable, str(HERE / "worker_ours.py")],
        "mplib": [str(args.peers_venv / "mplib" / "bin" / "python"), str(HERE / "worker_mplib.py")],
        "pyroboplan": [str(args.peers_venv / "pyroboplan" / "bin" / "python"), str(HERE / "worker_pyroboplan.py")],
    }
    workers = {s: Worker(s, argv_of[s], BUILD / "meta.json", BUILD / f"{s}.log") for s in systems}
    judge = Judge()
    runs = []
    try:
        for s, w in workers.items():  # warm-up (not recorded): first call pays imports and world building
            for p in {p["scene"]: p for p in problems}.values():
                w.call({"cmd": "plan", "problem": p, "budget_s": args.budget, "seed": 0})
        for rep in range(args.reps):
            for i, prob in enumerate(problems):
                k = (i + rep) % len(systems)
                order = systems[k:] + systems[:k]
                for s in order:
                    seed = 1000 * (rep + 1) + i
                    r = workers[s].call({"cmd": "plan", "problem": prob, "budget_s": args.budget, "seed": seed})
                    j = judge.judge(prob, r)
                    j.update(system=s, problem=prob["id"], rep=rep, seed=seed)
                    runs.append(j)
                line = "  ".join(f"{r['system']}:{'ok' if r['success'] else r['failure']}/{(r['plan_time_s'] or 0) * 1000:.0f}ms"
                                 for r in runs[-len(systems):])
                print(f"rep {rep} {prob['id']:<24} {line}", flush=True)
    finally:
        info = {s: w.info for s, w in workers.items()}
        for w in workers.values():
            w.close()
    res = summarize(runs, systems, problems)
    wall = time.perf_counter() - t_wall
    cfg = {"reps": args.reps, "budget_s": args.budget, "n_problems": len(problems), "systems": list(systems), "wall_s": wall,
           "command": "make bench-peers" if not args.limit else f"python -m bench.peers.run --limit {args.limit}",
           "order": "rotated per problem (ABC, BCA, CAB, ...)", "problems_file": "bench/peers/problems.json",
           "adl_not_planned": doc.get("adl_not_planned", [])}
    print(json.dumps(res["systems"], indent=1))
    if args.no_report:
        return 0
    return _report(runs, systems, problems, cfg, info)


def _report(runs, systems, problems, cfg, info, old=None) -> int:
    ids = {p["id"] for p in problems}
    res = summarize(runs, systems, [p for p in problems if p["id"] in ids])
    info.setdefault("mplib", {}); info.setdefault("pyroboplan", {})
    md = markdown(res, cfg, info) + "\n" + FINDINGS(res)
    plot(runs, systems, cfg["budget_s"])
    extra = {"date": old["date"], "machine": old["machine"]} if old else {}
    path = write_result("peers", {"config": cfg, "workers": info, **res, "runs": runs, "summary_md": md})
    if extra:  # a rebuilt report keeps the date and machine of the run it reports
        d = json.loads(path.read_text()); d.update(extra); path.write_text(json.dumps(d, indent=2))
    from bench.report import write_report

    print(f"wrote {path}, {FIG}, {write_report()}")
    return 0


def FINDINGS(res: dict) -> str:  # noqa: N802 - filled from the measured numbers
    S = res["systems"]
    L = ["### Findings about the peers (from this run)", ""]
    m = S.get("mplib")
    if m:
        L.append(f"- mplib: {m['colliding_results']} of its {m['returned']} returned trajectories collide with the world or the "
                 f"user when checked at 4 ms with our margins ({m['penetrating_results']} actually penetrate a body); "
                 f"{m.get('colliding_with_free_polyline', 0)} of those come from a polyline that is itself free, i.e. from the "
                 f"spline its TOPP fits through the simplified waypoints (checked only at the waypoints); its own checker flags "
                 f"{m.get('results_its_own_checker_flags', 0)} of its results when asked about its own 4 ms samples. It needs numpy < 2 "
                 "(crashes on import with numpy 2); its TOPP defaults to 1 rad/s and 1 rad/s² unless limits are passed (we pass ours); "
                 "with the vendor ±2π limits on J1/J4/J6 it would accept a goal shifted by 2π (hence the ±π URDF). Its OMPL seed is "
                 "not exposed: its runs are not reproducible.")
    if m and m.get("outside_joint_limits"):
        L.append(f"- mplib: {m['outside_joint_limits']} of its returned trajectories leave the joint limits of the URDF it was given "
                 "(its TOPP spline overshoots between waypoints; nothing checks the sampled trajectory).")
    pr = S.get("pyroboplan")
    if pr:
        L.append(f"- pyroboplan: {pr['colliding_results']} of its {pr['returned']} returned trajectories collide per our checker "
                 f"({pr['penetrating_results']} penetrate); its raw RRT path collided in {pr.get('raw_path_colliding', 0)} results and "
                 f"the shortcut path in {pr.get('shortcut_path_colliding', 0)}: `shortcut_path` splices the path as "
                 "`W[idx_low-1] → q_high` although it checked `q_low → q_high` (the new first edge is never checked), and its "
                 "collision resolution is 0.05 rad in joint space (≈ 35 mm at the tool). It cannot share mplib's environment: "
                 "pyroboplan 1.3.1 pins pin 4.0.0, which needs numpy ≥ 2, and its metadata also pins drake (installed here with "
                 "--no-deps, drake unused). Pure-Python collision loops make it the slowest.")
    L.append("")
    return "\n".join(L)


if __name__ == "__main__":
    raise SystemExit(main())
