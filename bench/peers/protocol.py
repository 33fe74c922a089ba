"""Worker side of the harness protocol (stdlib only: imported by the peer venvs too).

One JSON object per line. The harness sends ``{"cmd": "init", "meta": PATH}`` once, then
``{"cmd": "plan", "problem": {...}, "budget_s": s, "seed": n}`` per run and ``{"cmd": "quit"}``.
Every reply is one line: ``{"ok": bool, "plan_time_s": s, ...}``. Libraries that print to stdout
(mplib does) cannot corrupt the protocol: the protocol keeps a private copy of the original
stdout and file descriptor 1 is pointed at stderr.
"""

from __future__ import annotations

import json
import math
import os
import sys
import traceback


def inflate(shape: str, size, margin: float):
    """Shape grown by ``margin`` (spheres/capsules exactly; boxes and cylinders to a superset)."""
    s = [float(v) for v in size]
    m = float(margin)
    if shape == "box":
        return [v + 2 * m for v in s]
    if shape == "sphere":
        return [s[0] + m]
    if shape == "capsule":
        return [s[0] + m, s[1]]
    if shape == "cylinder":
        return [s[0] + m, s[1] + 2 * m]
    raise ValueError(f"unknown shape {shape!r}")


def quat_wxyz_to_matrix(q):
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


def pose_matrix(pose: dict):
    R = quat_wxyz_to_matrix(pose["quaternion_wxyz"])
    p = pose["position"]
    return [R[0] + [p[0]], R[1] + [p[1]], R[2] + [p[2]], [0.0, 0.0, 0.0, 1.0]]


def serve(make_worker) -> None:
    """Run the request loop. ``make_worker(meta: dict)`` returns an object with ``plan(problem, budget_s, seed) -> dict``."""
    out = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    worker = None
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        req = json.loads(line)
        cmd = req.get("cmd")
        try:
            if cmd == "init":
                with open(req["meta"]) as f:
                    meta = json.load(f)
                worker = make_worker(meta)
                reply = {"ok": True, "info": getattr(worker, "info", {})}
            elif cmd == "plan":
                reply = worker.plan(req["problem"], float(req["budget_s"]), int(req["seed"]))
            elif cmd == "quit":
                out.write(json.dumps({"ok": True}) + "\n")
                break
            else:
                reply = {"ok": False, "error": f"unknown command {cmd!r}"}
        except Exception as e:  # a crash of a peer is a failed run, reported, not a dead harness
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-2000:],
                     "plan_time_s": None}
        out.write(json.dumps(reply) + "\n")
        out.flush()
