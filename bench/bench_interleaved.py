"""Whole-ADL plans of two source trees, interleaved in one run (issue 13's before/after ratios).

Each tree gets one warm worker process (its own code on PYTHONPATH, one thread); the driver
sends both the same ADL and seed in turn (the order alternating), so a shared machine's load
falls on both alike. Reported per tree: median and p95 of the wall and CPU time per plan, stage
medians (wall, ms), per-ADL medians, and the per-plan ratios of the second tree to the first.
Compare ratios from one run, not absolute times across runs.

Usage: `python -m bench.bench_interleaved BEFORE_DIR AFTER_DIR [--seeds N]` (each a checkout or
export of the project, e.g. `git archive main | tar -x -C /tmp/main`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics as st
import subprocess
import sys
from pathlib import Path

STAGES = ("ik", "path", "parameterize", "setpoints", "verify", "stop")
ADLS = ("ground_pick", "table_pick", "shelf_pick", "pen_draw", "door_open", "closet_hanger")

# runs inside each tree: plans "ADL SEED" lines from stdin, one JSON line each
_WORKER = """
import json, sys, time
from planner.api import Planner
p = Planner(); p.plan({"adl": "ground_pick", "seed": 999})
print(json.dumps({"ready": True}), flush=True)
for line in sys.stdin:
    adl, seed = line.split()
    t = time.perf_counter(); c = time.process_time()
    r = p.plan({"adl": adl, "seed": int(seed)})
    print(json.dumps({"adl": adl, "ms": (time.perf_counter() - t) * 1000, "cpu": (time.process_time() - c) * 1000,
                      "ok": bool(r.ok), "timing": r.timing_ms, "n": len(r.stream) if r.ok else 0}), flush=True)
"""


def _p95(x):
    q = sorted(x)
    return q[int(round(0.95 * (len(q) - 1)))]


def run(trees: dict[str, Path], seeds: int) -> dict[str, list[dict]]:
    procs = {}
    for name, d in trees.items():
        env = {**os.environ, "PYTHONPATH": str(d), "OMP_NUM_THREADS": "1"}
        procs[name] = subprocess.Popen([sys.executable, "-c", _WORKER], cwd=d, env=env, text=True,
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE)
    for p in procs.values():
        json.loads(p.stdout.readline())
    rows = {k: [] for k in procs}
    order = list(procs)
    for seed in range(seeds):
        for adl in ADLS:
            for k in order:
                procs[k].stdin.write(f"{adl} {seed}\n")
                procs[k].stdin.flush()
                rows[k].append(json.loads(procs[k].stdout.readline()))
            order.reverse()
    for p in procs.values():
        p.stdin.close()
        p.wait()
    return rows


def report(rows: dict[str, list[dict]]) -> None:
    for k, rs in rows.items():
        for what in ("ms", "cpu"):
            v = [r[what] for r in rs]
            print(f"{k}: {'wall' if what == 'ms' else 'CPU '} ms per plan median {st.median(v):.0f} p95 {_p95(v):.0f};"
                  f" per ADL {dict((a, round(st.median(r[what] for r in rs if r['adl'] == a))) for a in ADLS)}")
        print(f"{k}: ok {sum(r['ok'] for r in rs)}/{len(rs)}; stage medians (wall ms)",
              {s: round(st.median(r["timing"][s] for r in rs), 1) for s in STAGES})
    a, b = list(rows)
    for what in ("ms", "cpu"):
        print(f"{b}/{a} per-plan {'wall' if what == 'ms' else 'CPU'} ratio: median "
              f"{st.median(y[what] / x[what] for x, y in zip(rows[a], rows[b])):.3f}")
    print(f"{b}/{a} stage sums:", {s: round(sum(y["timing"][s] for y in rows[b]) / max(sum(x["timing"][s] for x in rows[a]), 1e-9), 3)
                                  for s in STAGES})
    print("same setpoint counts:", all(x["n"] == y["n"] for x, y in zip(rows[a], rows[b])))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    names = ("before", "after")
    report(run(dict(zip(names, (args.before.resolve(), args.after.resolve()))), args.seeds))


if __name__ == "__main__":
    main()
