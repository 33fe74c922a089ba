"""Collision-checker throughput on one core: state checks/s (batched and single) and edges/s.

    .venv/bin/python -m bench.bench_collision [--scene default] [--seconds 2]

Writes bench/results/collision.json and prints a summary. States are uniform in the joint limits
(about half collide in the default scene); "typical edges" join a valid state to a valid state
0.3 rad away (max-norm, as an RRT range), the workload of OMPL's motion validator.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from planner.collision import CollisionChecker

RESULTS = Path(__file__).parent / "results" / "collision.json"


def _rate(fn, n_items: int, seconds: float) -> float:
    fn()  # warm up
    t0 = time.perf_counter()
    reps = 0
    while True:
        fn()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return reps * n_items / dt


def run(scene: str = "default", seconds: float = 2.0, seed: int = 0) -> dict:
    c = CollisionChecker(scene)
    lo, hi = np.array(c.robot.limits.lower), np.array(c.robot.limits.upper)
    rng = np.random.default_rng(seed)
    Q = rng.uniform(lo, hi, (20000, 6))
    valid = c.states_valid(Q)
    out = {"scene": scene, "pairs": c.pair_counts, "valid_fraction_random": float(valid.mean())}
    for batch in (1000, 100):
        chunks = [Q[i:i + batch] for i in range(0, 5000, batch)]
        out[f"states_per_s_batch{batch}"] = _rate(lambda: [c.states_valid(ch) for ch in chunks], 5000, seconds)
    singles = Q[:500]
    out["states_per_s_single_is_valid"] = _rate(lambda: [c.is_valid(q) for q in singles], len(singles), seconds)
    out["check_per_s_single"] = _rate(lambda: [c.check(q) for q in singles[:100]], 100, seconds)
    # typical edges: free start, free end 0.3 rad away
    free = Q[valid]
    edges = []
    i = 0
    while len(edges) < 300 and i < len(free):
        q0 = free[i]
        d = rng.uniform(-1, 1, 6)
        q1 = np.clip(q0 + 0.3 * d / np.max(np.abs(d)), lo, hi)
        if c.is_valid(q1):
            edges.append((q0, q1))
        i += 1
    res = [c.motion_valid(a, b) for a, b in edges]
    out["edges_valid_fraction"] = float(np.mean(res))
    out["edges_per_s"] = _rate(lambda: [c.motion_valid(a, b) for a, b in edges], len(edges), seconds)
    out["mean_displacement_bound_m"] = float(np.mean([c.displacement_bound(a, b) for a, b in edges]))
    out["machine"] = {"python": platform.python_version(), "cpu_count": os.cpu_count(), "processor": platform.processor()}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="default")
    ap.add_argument("--seconds", type=float, default=2.0)
    args = ap.parse_args(argv)
    doc = run(args.scene, args.seconds)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"collision checker, scene {doc['scene']!r} ({doc['pairs']['world']} world + {doc['pairs']['self']} self pairs):")
    print(f"  states_valid, batches of 1000: {doc['states_per_s_batch1000']:10.0f} states/s")
    print(f"  states_valid, batches of 100:  {doc['states_per_s_batch100']:10.0f} states/s")
    print(f"  is_valid, one state per call:  {doc['states_per_s_single_is_valid']:10.0f} states/s")
    print(f"  check (exact clearance):       {doc['check_per_s_single']:10.0f} states/s")
    print(f"  motion_valid, typical edges:   {doc['edges_per_s']:10.0f} edges/s "
          f"({doc['edges_valid_fraction'] * 100:.0f}% valid, mean bound {doc['mean_displacement_bound_m']:.2f} m)")
    print(f"  -> {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
