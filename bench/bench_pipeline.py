"""End-to-end planning time (request -> verified 250 Hz setpoints) per ADL and per stage.

Issue 4 targets: per free-space segment median <= 50 ms, p95 <= 250 ms over 50 seeds, 100 % success
on the six ADLs the paper found feasible. Also: how stage times grow with path length.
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


def run(seeds: int = 50) -> dict:
    from planner.adl_catalog import FEASIBLE_IN_PAPER
    from planner.api import Planner

    planner = Planner()
    per_adl = {}
    free_seg_ms = []
    growth = []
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
            for k in STAGES:
                stage[k].append(res.timing_ms.get(k, 0.0))
            n_free = sum(1 for s in res.segments if s.goal.kind == "free")
            free_seg_ms.append(wall / max(1, len(res.segments)))
            for s in res.segments:
                growth.append((float(s.path.length_rad), float(s.stream.duration), len(s.stream)))
            del n_free
        per_adl[adl] = {
            "success": (seeds - fails) / seeds,
            "median_ms": _pct(totals, 50), "p95_ms": _pct(totals, 95), "max_ms": _pct(totals, 100),
            "stage_median_ms": {k: _pct(v, 50) for k, v in stage.items()},
        }
        print(adl, per_adl[adl], flush=True)
    return {
        "seeds": seeds,
        "per_adl": per_adl,
        "per_segment_median_ms": _pct(free_seg_ms, 50),
        "per_segment_p95_ms": _pct(free_seg_ms, 95),
        "targets": {"segment_median_ms": 50, "segment_p95_ms": 250, "success": 1.0},
        "segment_growth_samples": growth[:400],
    }


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    res = run(n)
    print(write_result("pipeline", res))
