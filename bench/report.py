"""docs/BENCHMARKS.md from bench/results/*.json: the numbers of the last `make bench`, with date and machine."""

from __future__ import annotations

import json
from pathlib import Path

from bench.common import RESULTS, machine

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "BENCHMARKS.md"

INTRO = """# Benchmarks

Produced by `make bench` (this file is rewritten from `bench/results/*.json`; do not edit the
numbers by hand). The machine is a shared 2-core VM: absolute times are noisy, ratios measured in
one run are the meaningful comparisons. Targets come from the issues; a missed target is shown as
measured, never hidden.
"""


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
    if isinstance(v, (list, tuple)) and len(v) <= 8 and all(isinstance(x, (int, float)) for x in v):
        return "[" + ", ".join(_fmt(float(x)) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return str(v)


def _section(doc: dict, path: Path) -> list[str]:
    name = doc.get("name") or path.stem
    # every bench writes its date (common.write_result); the reliability bench's sections, each its own
    recorded = [v["recorded"] for v in doc.values() if isinstance(v, dict) and v.get("recorded")]
    date = doc.get("date") or (f"{max(recorded)} (latest section)" if recorded else "(date not recorded)")
    m = doc.get("machine")
    where = (f"{m.get('cpu', '?')} ({m.get('cores', '?')} cores, {m.get('memory', '')})" if isinstance(m, dict) and "cpu" in m
             else "(machine not recorded)")
    out = [f"## {name}", "", f"Run {date} on {where}; `bench/results/{path.name}`.", ""]
    if "summary_md" in doc:
        out += [doc["summary_md"], ""]
        return out
    out += ["| metric | value |", "| --- | --- |"]
    for k, v in doc.items():
        if k in ("name", "date", "machine", "summary_md") or isinstance(v, list) and len(v) > 8:
            continue
        if isinstance(v, dict) and any(isinstance(x, (dict, list)) for x in v.values()):
            for k2, v2 in v.items():
                out.append(f"| {k}.{k2} | {_fmt(v2)} |")
            continue
        out.append(f"| {k} | {_fmt(v)} |")
    return out + [""]


# (what, target, result file, path in it, how to show it, higher is better?)
TARGETS = (
    ("IK, all solutions per s (one core)", ">= 300", "ik", ("all_solutions_per_s",), "{:,.0f}", True, 300),
    ("IK, nearest-to-seed per s (local continuation)", ">= 5,000", "ik", ("local_nearest_per_s",), "{:,.0f}", True, 5000),
    ("IK, exact nearest (all solutions enumerated) per s", ">= 5,000", "ik", ("exact_nearest_per_s",), "{:,.0f}", True, 5000),
    ("IK success on random reachable poses", ">= 99.9 %", "ik", ("all_solutions_success",), "{:.2%}", True, 0.999),
    # issue 13: fast verified planning
    ("whole-ADL plan, six paper ADLs, warm process, median ms", "<= 100", "plan", ("warm", "median_ms"), "{:.0f}", False, 100),
    ("whole-ADL plan, p95 ms", "<= 200", "plan", ("warm", "p95_ms"), "{:.0f}", False, 200),
    ("`adl-motion plan` as a fresh process, s", "<= 3", "plan", ("cold", "cli_plan_fresh_process_s"), "{:.2f}", False, 3.0),
    ("first plan in a new worker, s", "<= 2", "plan", ("cold", "first_plan_new_worker_s"), "{:.2f}", False, 2.0),
    ("free-space segment, request to verified setpoints, median ms", "<= 25", "pipeline", ("free_segment_median_ms",), "{:.0f}", False, 25),
    ("free-space segment, p95 ms", "<= 100", "pipeline", ("free_segment_p95_ms",), "{:.0f}", False, 100),
    ("Planner.check (one state, with clearance) per s", ">= 10,000", "collision", ("check_per_s_single",), "{:,.0f}", True, 10000),
    ("state checks per s, batched, default scene incl. FK", ">= 300,000", "collision", ("states_per_s_batch1000",), "{:,.0f}", True, 300000),
    ("typical edges per s", ">= 10,000", "collision", ("edges_per_s",), "{:,.0f}", True, 10000),
    ("feasibility, Table 1 in plan mode, 2 workers, goals/s", ">= 10", "feasibility", ("table1_plan", "workers_2", "goals_per_s"), "{:.2f}", True, 10),
    ("our median planning time / mplib's (bench-peers)", "<= 0.5", "peers", ("paired", "mplib", "plan_time_ratio_median"), "{:.2f}", False, 0.5),
    ("250 Hz publish lateness p99 ms", "<= 1", "service", ("stream", "publish_lateness_ms", "lateness_p99_ms"), "{:.2f}", False, 1.0),
)


def _dig(doc, path):
    for k in path:
        doc = doc[k]
    return doc


BEFORE = RESULTS / "before"  # the results this round started from (bench/results/before/*.json)


def _value(docs: dict, name: str, path) -> float | None:
    try:
        return float(_dig(docs[name], path))
    except (KeyError, TypeError, ValueError):
        return None


def _targets(docs: dict, before: dict) -> list[str]:
    out = ["## Targets at a glance", "",
           "\"before\" is the result this round started from (`bench/results/before/`, each file dated inside).", "",
           "| metric | target | before | measured | met |", "| --- | --- | --- | --- | --- |"]
    for what, target, name, path, fmt, higher, bar in TARGETS:
        b = _value(before, name, path)
        was = fmt.format(b) if b is not None else "–"
        v = _value(docs, name, path)
        if v is None:
            out.append(f"| {what} | {target} | {was} | not measured | |")
            continue
        met = v >= bar if higher else v <= bar
        out.append(f"| {what} | {target} | {was} | {fmt.format(v)} | {'yes' if met else '**no**'} |")
    if "pipeline" in docs:
        ok = all(a["success"] == 1.0 for a in docs["pipeline"]["per_adl"].values())
        out.append(f"| the six feasible ADLs, success over {docs['pipeline']['seeds']} seeds | 100 % | | "
                   f"{'100 %' if ok else 'below 100 %'} | {'yes' if ok else '**no**'} |")
    return out + [""]


def _where_time_goes(docs: dict) -> list[str]:
    """The warm whole-ADL plan's stage medians (bench_plan), largest first."""
    stages = _dig(docs.get("plan", {}), ("warm", "stage_median_ms"))
    if not isinstance(stages, dict):
        return []
    total = _dig(docs["plan"], ("warm", "median_ms"))
    parts = ", ".join(f"{k} {v:.0f} ms" for k, v in sorted(stages.items(), key=lambda kv: -kv[1]))
    return ["## Where the time goes now", "",
            f"Warm whole-ADL plan (six paper ADLs x seeds, `bench/bench_plan.py`), stage medians: {parts}; "
            f"median plan {total:.0f} ms. Stage medians do not add up to the plan's median (different plans "
            "hold each median). `stop` is the stop envelope every reply carries.", ""]


# Planning choices this round changed, with the measured effect (issue 13 asks for success and durations
# before and after). The figures come from the result files named in each line.
CHOICES = """## Planning choices changed this round

- **OMPL simplification bounded** (`simplify_bounded`, 20 shortcut steps instead of
  `simplifySolution` without a budget, which took 340-470 ms on 3 of 20 random joint-goal plans).
- **Edge checks** (`CollisionChecker.motion_valid`): an interval the coverage bound does not prove is
  halved until proved or at most 8 mm long (before: sampled uniformly at 8 mm), and a self pair's
  closing speed counts only the joints between its two bodies. Verdicts equal the Python reference
  path and 400-sample dense checks on every shipped scene (tests/planner/test_kernels_geometry.py).
- **Blend gridpoints by corner angle** (`PathOptions.blend_turn_per_gridpoint_rad`): a blend gets one
  extra TOPP-RA gridpoint per 0.1 rad of its joint-space corner angle, at most 8 (before: always 8).
  Dense Cartesian paths (corners of 0.3-3.5 degrees) drop from ~10x to ~2x the uniform gridpoint
  density. Six paper ADLs x 5 seeds: 30/30 before and after, summed trajectory duration 360.4 s ->
  355.2 s, parameterize 0.67x (`bench_pipeline` `gridpoint_choice`, interleaved in one process);
  20 joint goals behind a blocking box (OMPL paths): 20/20 both, durations 70.60 s -> 70.65 s.
  The refinement is unchanged (compiled profiles equal toppra's, 1e-9).
{smoothing}{cartesian}
Effect, measured: {effect}
"""

SMOOTHING = """- **Smoothing window from a jerk budget** (`ParameterizationOptions.smoothing_jerk_fraction`): the
  time law's box filter is w = 2 max(a_i/j_i) / 0.84 = 0.238 s (before: 2 max(a_i/j_i) = 0.2 s). A full
  reversal of TOPP-RA's acceleration budget then makes 0.8 of the jerk limit, inside the reference's
  0.9 jerk margin, so its bang-bang switches no longer make the refinement re-solve TOPP-RA
  (re-solves per segment 1.14 -> 0.45 on the six ADLs x 5 seeds, counted once by hand).
  Six paper ADLs x {seeds} seeds: {ok_b:.0f}/{n} before, {ok_n:.0f}/{n} now; summed trajectory duration
  {d_b:.1f} s -> {d_n:.1f} s; parameterize {ratio:.2f}x (`bench_pipeline` `smoothing_choice`,
  interleaved in one process). {jn} random joint goals from HOME: {jok_b:.0f}/{jn} before, {jok_n:.0f}/{jn} now,
  summed durations {jd_b:.2f} s -> {jd_n:.2f} s (each move is w longer).
"""


CARTESIAN = """- **Cartesian segments as a spline** (`PathOptions.cartesian_shape`): an IK chain (approach, lift,
  level carry, a door's arc, each line of the drawn rectangle) is interpolated by a C2 cubic spline
  within the same 0.01 rad bound (measured; blends where it is beyond), instead of blending each of its sampling
  corners; the blends' bursts of curvature had the jerk set the speed. "now" includes the 0.25 m/s
  cap on a door's swing and a drawer's pull added with it (`MOVED_BODY_SPEED_MPS`; the oven door
  swung at 0.46 m/s without it, 0.12 m/s with blends), and, in both, a drawn polyline as one segment per
  line, the pen at rest at its corners (a spline swung 1-2 mm beyond them). Six paper ADLs x {seeds} seeds:
  {ok_b:.0f}/{n} before, {ok_n:.0f}/{n} now; summed trajectory duration {d_b:.1f} s -> {d_n:.1f} s;
  parameterize {ratio:.2f}x. feed, phone_ear, hold_heavy at 2 kg x {seeds}: {aok_b:.0f}/{an} before,
  {aok_n:.0f}/{an} now, {ad_b:.1f} s -> {ad_n:.1f} s. {jn} random joint goals (no Cartesian segment):
  {jd_b:.2f} s -> {jd_n:.2f} s (`bench_pipeline` `cartesian_shape_choice`, interleaved in one process).
"""


def _choice(docs: dict, key: str, title: str, template: str) -> str:
    """The paragraph of a before/after planning choice (``bench_pipeline``'s ``key``): ``template`` filled
    with its counts and sums (prefix ``j`` the joint goals, ``a`` the assistance ADLs, where measured)."""
    c = docs.get("pipeline", {}).get(key)
    if not c:
        return f"- **{title}**: not measured in this run (`python -m bench.bench_pipeline`).\n"
    fields = {"seeds": c["seeds"], "ratio": c["parameterize_ratio_now_over_before"]}
    for prefix, part in (("", c), ("j", c.get("joint_goals")), ("a", c.get("assistance"))):
        if part:
            n = part["n"]
            fields.update({f"{prefix}n": n, f"{prefix}ok_b": part["before"]["success"] * n,
                           f"{prefix}ok_n": part["now"]["success"] * n, f"{prefix}d_b": part["before"]["duration_sum_s"],
                           f"{prefix}d_n": part["now"]["duration_sum_s"]})
    return template.format(**fields)


def _choices(docs: dict, before: dict) -> list[str]:
    bits = []
    ok = _dig(docs.get("pipeline", {}), ("per_adl",))
    if isinstance(ok, dict):
        rate = min(a["success"] for a in ok.values())
        bits.append(f"the six paper ADLs succeed on {100 * rate:.0f} % of {docs['pipeline']['seeds']} seeds (bench_pipeline)")
    for label, src in (("before", before), ("now", docs)):
        runs = [r for r in src.get("peers", {}).get("runs", []) if r.get("system") == "ours"]
        if runs:
            ok_runs = [r for r in runs if r.get("success")]
            durations = sorted(r["duration_s"] for r in ok_runs)
            med = durations[len(durations) // 2] if durations else float("nan")
            bits.append(f"bench-peers {label} ({src['peers'].get('date', '')[:10]}): ours {len(ok_runs)}/{len(runs)} runs "
                        f"verified, median trajectory {med:.2f} s")
    return CHOICES.format(effect="; ".join(bits) + ".", smoothing=_choice(docs, "smoothing_choice", "Smoothing window from a jerk budget", SMOOTHING),
                          cartesian=_choice(docs, "cartesian_shape_choice", "Cartesian segments as a spline",
                                            CARTESIAN)).splitlines() + [""]


def _read_results(folder: Path) -> dict:
    """The result documents of a folder, by name; an unreadable file is left out."""
    docs = {}
    for p in sorted(folder.glob("*.json")):
        try:
            docs[p.stem] = json.loads(p.read_text())
        except (ValueError, OSError):
            continue
    return docs


def write_report() -> Path:
    lines = [INTRO]
    m = machine()
    lines += [f"Machine of the last report: {m['cpu']}, {m['cores']} cores, {m['memory']}, Python {m['python']}.", ""]
    docs, before = _read_results(RESULTS), _read_results(BEFORE)
    lines += _targets(docs, before)
    lines += _where_time_goes(docs)
    lines += _choices(docs, before)
    for name, doc in docs.items():
        lines += _section(doc, RESULTS / f"{name}.json")
    DOC.parent.mkdir(exist_ok=True)
    DOC.write_text("\n".join(lines))
    return DOC


if __name__ == "__main__":
    print(write_report())
