"""``python -m planner.kernels``: compile or load every kernel (run by ``make`` after install)."""
from __future__ import annotations

import time

from planner.kernels import prune_stale_caches, warm

if __name__ == "__main__":
    t0 = time.perf_counter()
    per_module = warm()
    parts = ", ".join(f"{name} {s:.1f} s" for name, s in per_module.items()) or "no kernels"
    print(f"compiled kernels ready in {time.perf_counter() - t0:.1f} s ({parts})")
    stale = prune_stale_caches()
    if stale:
        print(f"removed {len(stale)} kernel cache(s) of earlier sources")
