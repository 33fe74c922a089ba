"""IK throughput and success on random reachable poses (one process, one thread).

Targets (issue 2): >= 5,000 nearest-to-seed queries/s, >= 300 all-solution queries/s, success >= 99.9%.
"""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402
from planner.ik import InverseKinematics  # noqa: E402
from planner.kinematics import Kinematics  # noqa: E402


def _same(a, b):
    return float(np.max(np.abs(np.mod(a - b + math.pi, 2 * math.pi) - math.pi))) < 1e-6


def run(n: int = 5000, seed: int = 1) -> dict:
    ik, kin = InverseKinematics(), Kinematics()
    rng = np.random.default_rng(seed)
    Q = rng.uniform(ik.lower, ik.upper, size=(n, 6))
    Ts = [kin.flange(q) for q in Q]
    seeds = Q + rng.normal(0.0, 0.05, size=Q.shape)  # a nearby seed, as along a path
    # each query kind once before its timing: a kernel loaded (or compiled) from the disk cache inside the
    # timed loop would be counted as queries
    ik.solve_all(Ts[0]), ik.solve_local(Ts[0], seeds[0]), ik.solve_nearest(Ts[0], seeds[0])

    t0 = time.perf_counter()
    found = sum(any(_same(s.q, q) for s in ik.solve_all(T).solutions) for q, T in zip(Q, Ts))
    t_all = time.perf_counter() - t0

    t0 = time.perf_counter()
    ok_local = sum(ik.solve_local(T, s) is not None for T, s in zip(Ts, seeds))
    t_local = time.perf_counter() - t0

    m = min(n, 2000)
    t0 = time.perf_counter()
    ok_near = sum(ik.solve_nearest(T, s) is not None for T, s in zip(Ts[:m], seeds[:m]))
    t_near = time.perf_counter() - t0
    return {
        "queries": n,
        "all_solutions_per_s": n / t_all,
        "all_solutions_success": found / n,
        "local_nearest_per_s": n / t_local,
        "local_nearest_success": ok_local / n,
        "exact_nearest_per_s": m / t_near,
        "exact_nearest_success": ok_near / m,
        "targets": {"nearest_per_s": 5000, "all_per_s": 300, "success": 0.999},
    }


if __name__ == "__main__":
    res = run()
    path = write_result("ik", res)
    for k, v in res.items():
        print(f"{k}: {v}")
    print(f"-> {path}")
