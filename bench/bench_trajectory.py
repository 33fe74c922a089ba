"""Timing of the trajectory stages (TOPP-RA, ruckig following, verification) against path length.

Run: .venv/bin/python bench/bench_trajectory.py  -> bench/results/trajectory.json and a summary.
Not a test: nothing here asserts on time.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from bench.common import write_result
from planner.parameterization import ParameterizationOptions, parameterize
from planner.path_geometry import build_path
from planner.robot_model import RobotModel
from planner.setpoints import ArmState, follow, stop_from
from planner.verification import verify

REPEATS = 5


def _random_path(rng, n_waypoints: int) -> np.ndarray:
    lim = RobotModel.default().limits.arrays()
    W = np.cumsum(rng.uniform(-0.5, 0.5, size=(n_waypoints, 6)), axis=0) * np.array([1, 0.3, 0.3, 1, 0.5, 1])
    return np.clip(W, lim["lower"] + 0.1, lim["upper"] - 0.1)


def _median_ms(fn, repeats=REPEATS):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), out


def bench_gridpoints(rng) -> list[dict]:
    """A single TOPP-RA solve (velocity, acceleration, torque, speed caps) at fixed gridpoint counts."""
    W = _random_path(rng, 5)
    path = build_path(W)
    a, b = path.path_interval
    rows = []
    one_pass = ParameterizationOptions(max_refinements=0)
    for n in (50, 100, 200):
        grid = np.linspace(a, b, n)
        ms, tr = _median_ms(lambda: parameterize(W, payload_kg=1.0, gridpoints=grid, options=one_pass))
        rows.append({"gridpoints": n, "toppra_ms": ms, "duration_s": tr.duration})
    return rows


def bench_lengths(rng) -> list[dict]:
    rows = []
    for n_wp in (2, 4, 8, 16):
        W = _random_path(rng, n_wp)
        p_ms, tr = _median_ms(lambda: parameterize(W, payload_kg=1.0))
        f_ms, st = _median_ms(lambda: follow(tr))
        v_ms, rep = _median_ms(lambda: verify(st, payload_kg=1.0, goal=W[-1]))
        k = len(st) // 2
        s_ms, _ = _median_ms(lambda: stop_from(ArmState.of(st.q[k], st.qd[k], st.qdd[k])))
        rows.append(
            {
                "waypoints": n_wp,
                "path_length_rad": tr.path.length,
                "gridpoints": tr.n_gridpoints,
                "refinements": tr.refinements,
                "duration_s": tr.duration,
                "setpoints": len(st),
                "parameterize_ms": p_ms,
                "follow_ms": f_ms,
                "ruckig_us_per_step": f_ms * 1e3 / len(st),
                "verify_ms": v_ms,
                "stop_ms": s_ms,
                "path_deviation_polyline_rad": tr.path.deviation_rad,
                "setpoint_deviation_rad": st.max_path_deviation_rad,
                "setpoint_tcp_deviation_m": st.max_tcp_deviation_m,
                "verified": rep.ok,
            }
        )
    return rows


def main() -> None:
    rng = np.random.default_rng(0)
    parameterize(_random_path(rng, 3))  # warm caches (pinocchio payload models, imports)
    result = {
        "repeats": REPEATS,
        "toppra_by_gridpoints": bench_gridpoints(rng),
        "pipeline_by_length": bench_lengths(rng),
    }
    path = write_result("trajectory", result)
    print("TOPP-RA, one solve with torque constraints (median ms):")
    for r in result["toppra_by_gridpoints"]:
        print(f"  {r['gridpoints']:4d} gridpoints  {r['toppra_ms']:7.2f} ms")
    print("by path length: wp  len(rad) grid ref  T(s)  param(ms) follow(ms) us/step verify(ms) dev(rad)  tcp dev(m) ok")
    for r in result["pipeline_by_length"]:
        print(
            f"  {r['waypoints']:3d} {r['path_length_rad']:8.2f} {r['gridpoints']:4d} {r['refinements']:3d} {r['duration_s']:5.2f}"
            f" {r['parameterize_ms']:9.1f} {r['follow_ms']:10.1f} {r['ruckig_us_per_step']:7.1f} {r['verify_ms']:10.1f}"
            f" {r['setpoint_deviation_rad']:9.2e} {r['setpoint_tcp_deviation_m']:10.2e} {r['verified']}"
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
