"""`make bench`: run every benchmark (each writes bench/results/<name>.json) and write docs/BENCHMARKS.md."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
# Order matters only for reading; each runs in its own process so one cannot warm another.
BENCHES = ("bench_ik", "bench_collision", "bench_trajectory", "bench_pipeline", "bench_plan", "bench_service", "bench_feasibility")


def main(argv: list[str]) -> int:
    only = set(argv) or None
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    failed = []
    for name in BENCHES:
        if only and name not in only:
            continue
        if not (ROOT / "bench" / f"{name}.py").exists():
            continue
        print(f"== {name}", flush=True)
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", f"bench.{name}"], cwd=ROOT, env=env)
        print(f"   ({time.perf_counter() - t0:.0f} s, exit {r.returncode})", flush=True)
        if r.returncode != 0:
            failed.append(name)
    from bench.report import write_report

    path = write_report()
    print(f"wrote {path}")
    if failed:
        print("failed:", ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
