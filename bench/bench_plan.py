"""Whole-ADL planning time as a user meets it, and cold start (issue 13).

- warm: the six paper-feasible ADLs x SEEDS seeds through the Python API in one warm process
  (`Planner().plan({"adl": ..., "seed": ...})`): median and p95 of the wall time, stage medians,
  success. Targets: median <= 100 ms, p95 <= 200 ms.
- cold: `adl-motion plan --adl table_pick --json` as a fresh process (wall time, target <= 3 s),
  with the kernels' disk cache warm (as `make` leaves it) and, for the record, cold (an empty
  NUMBA_CACHE_DIR: what a user would pay if the cache were never warmed).
- first plan in a new worker: a fresh interpreter that builds a Planner and plans once, timed
  from the interpreter's start (target <= 2 s).
- first-per-ADL overhead: in the warm process, each ADL's first plan minus the median of its
  later ones (the per-scene and per-ADL work a Planner does once: pipelines, compiled tasks,
  checkers); ``prepared`` is the same after ``Planner.prepare()`` (what the pool workers do).

Fresh processes run as an installed package would: with the project's byte code written (one
untimed run first, ``PYTHONDONTWRITEBYTECODE`` unset), so the figure is not the compiler's. Each
carries its CPU time (user + system) beside the wall time: on a shared machine the wall time
includes other processes' turns.

Usage: `python -m bench.bench_plan [--seeds N]`.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from bench.common import write_result  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
STAGES = ("ik", "path", "parameterize", "setpoints", "verify", "stop")

_FIRST_PLAN = """
import time, json
t0 = time.perf_counter()
from planner.api import Planner
p = Planner()
t1 = time.perf_counter()
r = p.plan({"adl": "table_pick", "seed": 0})
t2 = time.perf_counter()
print(json.dumps({"ok": bool(r.ok), "import_and_build_s": t1 - t0, "first_plan_s": t2 - t1}))
"""


def _pct(x, p):
    return float(np.percentile(np.asarray(x, dtype=float), p)) if len(x) else None


def first_plan_overhead(seeds: int, prepare: bool) -> dict:
    """Per ADL: the CPU time of its first plan in a Planner minus the median of its next ``seeds - 1``
    (ms; CPU, not wall: the difference is a few tens of ms, less than other processes' turns on a
    shared machine). The Planner first plans another ADL in its own scene (``hold_medicine``), so the
    process's one-off work (kernels, caches of the stages) is not counted; ``prepare``: it then ran
    ``prepare()`` for the six."""
    from planner.adl_catalog import FEASIBLE_IN_PAPER
    from planner.api import Planner

    planner = Planner()
    planner.plan({"adl": "hold_medicine", "seed": 999})
    if prepare:
        planner.prepare(FEASIBLE_IN_PAPER)
    out = {}
    for adl in FEASIBLE_IN_PAPER:
        cpus = []
        for seed in range(max(2, seeds)):
            c0 = time.process_time()
            planner.plan({"adl": adl, "seed": seed})
            cpus.append((time.process_time() - c0) * 1000)
        out[adl] = {"first_cpu_ms": round(cpus[0], 1), "next_median_cpu_ms": round(_pct(cpus[1:], 50), 1),
                    "overhead_ms": round(cpus[0] - _pct(cpus[1:], 50), 1)}
    out["total_overhead_ms"] = round(sum(v["overhead_ms"] for v in out.values()), 1)
    return out


def warm_plans(seeds: int) -> dict:
    from planner.adl_catalog import FEASIBLE_IN_PAPER
    from planner.api import Planner

    planner = Planner()
    planner.plan({"adl": FEASIBLE_IN_PAPER[0], "seed": 999})  # builds the scene's pipeline once
    walls, cpus, fails, stage = [], [], [], {k: [] for k in STAGES}
    per_adl = {}
    for adl in FEASIBLE_IN_PAPER:
        mine = []
        for seed in range(seeds):
            t0, c0 = time.perf_counter(), time.process_time()
            res = planner.plan({"adl": adl, "seed": seed})
            wall, cpu = (time.perf_counter() - t0) * 1000, (time.process_time() - c0) * 1000
            if not res.ok:
                fails.append(f"{adl}/{seed}")
                continue
            walls.append(wall)
            cpus.append(cpu)
            mine.append(wall)
            for k in STAGES:
                stage[k].append(res.timing_ms.get(k, 0.0))
        per_adl[adl] = {"median_ms": _pct(mine, 50), "p95_ms": _pct(mine, 95), "success": len(mine) / seeds}
        print(adl, per_adl[adl], flush=True)
    return {
        "seeds": seeds,
        "plans": len(walls) + len(fails),
        "failed": fails,
        "median_ms": _pct(walls, 50),
        "p95_ms": _pct(walls, 95),
        # the process's CPU time per plan: on a shared machine the wall time includes other
        # processes' turns, the CPU time does not (single-threaded: OMP_NUM_THREADS=1)
        "cpu_median_ms": _pct(cpus, 50),
        "cpu_p95_ms": _pct(cpus, 95),
        "stage_median_ms": {k: _pct(v, 50) for k, v in stage.items()},
        "per_adl": per_adl,
    }


def _run(cmd: list[str], env: dict) -> tuple[float, subprocess.CompletedProcess, float]:
    """Wall seconds, the process, and its CPU seconds (user + system, its children included)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, r, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def cold_start() -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as installed: the byte code is there after the first run
    cli = [sys.executable, "-m", "clients.cli", "plan", "--adl", "table_pick", "--json"]
    out: dict = {}
    _run(cli, env)  # untimed: writes the byte code
    walls, cpus = [], []
    for _ in range(3):
        wall, r, cpu = _run(cli, env)
        ok = r.returncode == 0 and json.loads(r.stdout or "{}").get("ok") is True
        walls.append(wall if ok else float("nan"))
        cpus.append(cpu if ok else float("nan"))
    out["cli_plan_fresh_process_s"] = float(np.nanmedian(walls))
    out["cli_plan_fresh_process_cpu_s"] = float(np.nanmedian(cpus))
    with tempfile.TemporaryDirectory() as empty:
        wall, r, _ = _run(cli, dict(env, NUMBA_CACHE_DIR=empty))
        out["cli_plan_fresh_process_jit_cache_cold_s"] = wall if r.returncode == 0 else None
    firsts, cpus = [], []
    for _ in range(3):
        wall, r, cpu = _run([sys.executable, "-c", _FIRST_PLAN], env)
        if r.returncode == 0:
            doc = json.loads(r.stdout.strip().splitlines()[-1])
            firsts.append(doc["import_and_build_s"] + doc["first_plan_s"])
            cpus.append(cpu)
    out["first_plan_new_worker_s"] = _pct(firsts, 50)
    out["first_plan_new_worker_cpu_s"] = _pct(cpus, 50)  # the whole process, its exit included
    return out


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--cold-only", action="store_true", help="only the fresh-process and first-plan figures")
    args = ap.parse_args(argv)
    if args.cold_only:
        print(json.dumps({"cold": cold_start(), "first_per_adl": first_plan_overhead(args.seeds, prepare=False)}))
        return 0
    doc = {"warm": warm_plans(args.seeds), "cold": cold_start(),
           "first_per_adl": {"plain": first_plan_overhead(args.seeds, prepare=False),
                             "prepared": first_plan_overhead(args.seeds, prepare=True)},
           "targets": {"median_ms": 100, "p95_ms": 200, "cli_plan_fresh_process_s": 3.0, "first_plan_new_worker_s": 2.0},
           "command": f"python -m bench.bench_plan --seeds {args.seeds}"}
    print(json.dumps(doc["cold"]), flush=True)
    path = write_result("plan", doc)
    print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
