"""Service benchmark: plan round trip (new / repeated), streaming jitter and rate at 250 Hz.

    .venv/bin/python -m bench.bench_service [--seconds 4] [--fake]

Runs `adl-motion serve` and `adl-motion sim-arm` as processes on a free loopback port; writes
bench/results/service.json. Jitter = lateness of each setpoint's publication against its absolute
deadline (from the executor's own record) and receive inter-arrival deviation from 4 ms (measured
here, on the receiving side). Uses the real planner when planner.api exists, else --fake.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.common import write_result  # noqa: E402
from core.arm import HOME  # noqa: E402  (where the simulated arm starts)
from harness.e2e_helpers import Recorder  # noqa: E402
from harness.procs import FAKE, free_port, plan_from_arm, ready_client, service, sim_arm  # noqa: E402


def _goal(i: int) -> dict:
    """Distinct collision-free joint goals in the default scene (a fan of J1 angles in front of the chair)."""
    return {"joints": [0.9 - 0.04 * i, 0.2, -1.4, 0.4, 1.1, -0.3], "seed": 1}


def _throughput(tmp: Path, factory: str, workers: int, n: int = 12) -> dict:
    """n distinct plan requests sent at once from n threads (queue large enough: no busy)."""
    from concurrent.futures import ThreadPoolExecutor

    port = free_port()
    with service(tmp, port, workers=workers, queue=n + 4, factory=factory, heartbeat_ms=250):
        c = ready_client(port, workers=workers, arm=False, timeout=120)
        reqs = [dict(_goal(i), start=list(HOME)) for i in range(n)]
        c.plan(dict(reqs[0], seed=99), timeout=120)  # warm every worker's first-plan costs a little
        t0 = time.perf_counter()
        with ThreadPoolExecutor(n) as pool:
            done = list(pool.map(lambda r: c.plan(r, timeout=300), reqs))
        wall = time.perf_counter() - t0
        c.close()
    return {"requests": n, "ok": sum(1 for d in done if d.get("ok")), "wall_s": wall, "plans_per_s": n / wall}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--fake", action="store_true", help="use the test planner (quintic motions)")
    args = ap.parse_args(argv)
    real = not args.fake and importlib.util.find_spec("planner.api") is not None
    factory = "planner.api:Planner" if real else FAKE
    tmp, port = Path(tempfile.mkdtemp()), free_port()
    out: dict = {"planner": factory}
    with service(tmp, port, factory=factory, heartbeat_ms=250), sim_arm(tmp, port, watchdog_cycles=60):
        c = ready_client(port, timeout=120)
        rec = Recorder(c)
        # plan round trips: new (distinct goals) and repeated (served from the store)
        new, rep = [], []
        for i in range(5):
            req = dict(_goal(i), start=list(HOME)) if real else {"joints": [0.2 + 0.05 * i, -0.2, -0.4, 0.3, 0.4, 0.5],
                                                                     "start": [0.0] * 6, "seed": 1}
            t0 = time.perf_counter(); c.plan(req, timeout=120); new.append(time.perf_counter() - t0)
            t0 = time.perf_counter(); c.plan(req, timeout=120); rep.append(time.perf_counter() - t0)
        out["plan_round_trip_ms"] = {"new_median": 1e3 * float(np.median(new)), "repeated_median": 1e3 * float(np.median(rep))}
        # streaming: a motion of about --seconds from the arm's joints
        d = args.seconds * 0.6 / 1.875
        plan = plan_from_arm(c, _goal(0)["joints"] if real else [d, -0.2, -0.4, 0.3, 0.4, 0.5])
        ex = c.execute(plan["plan_id"])
        ev = ex.wait(60)
        sp = rec.setpoints(ex.execution_id)
        t = np.array([s[0] for s in sp])
        gaps = np.diff(t) * 1e3
        dev = np.abs(gaps - 4.0)
        out["stream"] = {
            "event": ev["event"], "n_setpoints": plan["n_setpoints"], "received": len(sp),
            "receive_rate_hz": (len(t) - 1) / (t[-1] - t[0]),
            "receive_interarrival_dev_ms": {"p50": float(np.percentile(dev, 50)), "p99": float(np.percentile(dev, 99)),
                                            "max": float(dev.max())},
            "publish_lateness_ms": ev.get("timing"),
        }
        rec.close()
        c.close()
    out["concurrent_plans"] = {f"{w}_workers": _throughput(tmp, factory, w) for w in (1, 2)}
    one, two = out["concurrent_plans"]["1_workers"], out["concurrent_plans"]["2_workers"]
    out["concurrent_plans"]["speedup_2_vs_1"] = two["plans_per_s"] / one["plans_per_s"]
    write_result("service", out)
    s = out["stream"]
    print(f"planner {factory}")
    print(f"plan round trip: new {out['plan_round_trip_ms']['new_median']:.1f} ms, repeated "
          f"{out['plan_round_trip_ms']['repeated_median']:.2f} ms (median of 5)")
    print(f"stream ({s['event']}): {s['received']}/{s['n_setpoints']} received at {s['receive_rate_hz']:.2f} Hz; "
          f"publish lateness {s['publish_lateness_ms']}; receive jitter p50 {s['receive_interarrival_dev_ms']['p50']:.3f} "
          f"p99 {s['receive_interarrival_dev_ms']['p99']:.3f} ms")
    cp = out["concurrent_plans"]
    print(f"concurrent plans: 1 worker {cp['1_workers']['plans_per_s']:.2f}/s, 2 workers {cp['2_workers']['plans_per_s']:.2f}/s "
          f"(x{cp['speedup_2_vs_1']:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
