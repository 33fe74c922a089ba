"""Collision-checker throughput on one core: state checks/s (batched and single), edges/s and the
minimum clearance of a 2,400-setpoint stream, for the compiled checker and the numpy reference
(``compiled=False``) in the same run, plus the numba JIT cost per process (cold cache vs warm).

    .venv/bin/python -m bench.bench_collision [--scene default] [--seconds 2] [--no-jit]

Writes bench/results/collision.json and prints a summary. States are uniform in the joint limits
(about half collide in the default scene); "typical edges" join a valid state to a valid state
0.3 rad away (max-norm, as an RRT range), the workload of OMPL's motion validator, one call each
(``motion_valid``) and all in one call (``edges_valid``). The stream is a 2,400-sample joint path
through free states (an ADL plan's size); the carried-box rows hold the hanger (its free states of
that stream, the same edges), and ``variant_build_ms`` is the cost of that checker variant.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from bench.common import write_result
from planner.collision import CollisionChecker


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


def run(scene: str = "default", seconds: float = 2.0, seed: int = 0, compiled: bool = True) -> dict:
    c = CollisionChecker(scene, compiled=compiled)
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
    E0, E1 = np.array([a for a, _ in edges]), np.array([b for _, b in edges])
    out["edges_per_s_batched"] = _rate(lambda: c.edges_valid(E0, E1), len(edges), seconds)
    out["mean_displacement_bound_m"] = float(np.mean([c.displacement_bound(a, b) for a, b in edges]))
    via = free[:6]
    stream = np.concatenate([a + np.linspace(0, 1, 480, endpoint=False)[:, None] * (b - a) for a, b in zip(via[:-1], via[1:])])
    out["min_clearance_stream_setpoints"] = len(stream)
    out["min_clearance_stream_per_s"] = _rate(lambda: c.min_clearance(stream), 1, seconds)
    # carrying a box (the hanger): its pairs are exact in the kernel, python-fcl only in the band
    t0 = time.perf_counter()
    carry = c.with_attached("hanger")
    out["variant_build_ms"] = (time.perf_counter() - t0) * 1000  # the scene's tables are shared
    held = stream[carry.states_valid(stream)]
    out["carried_box_stream_setpoints"] = len(held)
    out["carried_box_min_clearance_stream_per_s"] = _rate(lambda: carry.min_clearance(held), 1, seconds)
    out["carried_box_edges_per_s"] = _rate(lambda: carry.edges_valid(E0, E1), len(edges), seconds)
    out["region_distances_stream_per_s"] = _rate(lambda: c.region_distances(stream, near_m=0.3), 1, seconds)
    return out


def jit_seconds() -> dict:
    """Seconds for a fresh process to import and warm every kernel module (what `make warm` runs): with
    an empty numba cache (cold JIT), then again on the cache that run wrote (warm)."""
    code = "import time; t = time.perf_counter(); import planner.kernels as k; k.warm(); print(time.perf_counter() - t)"
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("cold", "warm"):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            out[f"jit_{label}_s"] = float(res.stdout.strip().splitlines()[-1])
    return out


_ROWS = (("states_per_s_batch1000", "states_valid, batches of 1000", "states/s"),
         ("states_per_s_batch100", "states_valid, batches of 100", "states/s"),
         ("states_per_s_single_is_valid", "is_valid, one state per call", "states/s"),
         ("check_per_s_single", "check (exact clearance)", "states/s"),
         ("edges_per_s", "motion_valid, typical edges", "edges/s"),
         ("edges_per_s_batched", "edges_valid, the same edges", "edges/s"),
         ("min_clearance_stream_per_s", "min_clearance, 2,400 setpoints", "streams/s"),
         ("carried_box_min_clearance_stream_per_s", "the same, carrying a box", "streams/s"),
         ("carried_box_edges_per_s", "edges_valid, carrying a box", "edges/s"),
         ("region_distances_stream_per_s", "region_distances, 2,400, near", "streams/s"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="default")
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--no-jit", action="store_true", help="skip the cold/warm JIT measurement")
    args = ap.parse_args(argv)
    # the compiled figures at the top level (bench/report.py reads them), the reference beside them
    doc = run(args.scene, args.seconds)
    doc["reference"] = run(args.scene, args.seconds, compiled=False)
    if not args.no_jit:
        doc["jit"] = jit_seconds()
    path = write_result("collision", doc)
    c, r = doc, doc["reference"]
    print(f"collision checker, scene {c['scene']!r} ({c['pairs']['world']} world + {c['pairs']['self']} self pairs), "
          f"compiled vs numpy reference, same run:")
    for key, label, unit in _ROWS:
        print(f"  {label:32s} {c[key]:10.0f} vs {r[key]:8.0f} {unit:9s} ({c[key] / r[key]:.1f}x)")
    print(f"  edges {c['edges_valid_fraction'] * 100:.0f}% valid, mean bound {c['mean_displacement_bound_m']:.2f} m; "
          f"a carried-box variant builds in {c['variant_build_ms']:.1f} ms")
    if "jit" in doc:
        print(f"  numba per process: cold JIT {doc['jit']['jit_cold_s']:.1f} s, warm from cache {doc['jit']['jit_warm_s']:.2f} s")
    print(f"  -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
