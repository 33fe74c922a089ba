"""Bad requests for the service (issue 8 §2), shared by tests/reliability and bench/bench_reliability.py.

``bad_request(rng)`` -> (key suffix, payload bytes | None, category): raw bytes, truncated and huge
payloads, deep nesting, NaN/inf, wrong types, unknown keys, wrong lengths, unknown ADL, out-of-limit
joints, non-unit quaternions, bad scene paths, garbage plan ids -- on every queryable.
``is_structured(doc)`` is the contract every reply must meet.
"""

from __future__ import annotations

import json
import random
import re
import threading
import time
from collections import Counter
from pathlib import Path

SNAKE = re.compile(r"^[a-z][a-z0-9_]*$")
GOOD_PLAN = {"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "start": [0, 0, 0, 0, 0, 0], "seed": 1}
KEYS = ("plan", "feasibility", "execute", "stop", "service/status", "plans/x")


def _junk_value(rng: random.Random, depth: int = 0):
    r = rng.random()
    if r < 0.15:
        return rng.choice([None, True, False])
    if r < 0.35:
        return rng.choice([0, -1, 2**70, -(2**63), 1e308, -1e-320, 3.5])
    if r < 0.45:
        return rng.choice([float("nan"), float("inf"), float("-inf")])
    if r < 0.6:
        return rng.choice(["", "x" * rng.randint(1, 300), "table_pick", "\u0000\ud7ff", "../../etc/passwd", "NaN"])
    if r < 0.8 and depth < 3:
        return [_junk_value(rng, depth + 1) for _ in range(rng.randint(0, 8))]
    if depth < 3:
        return {rng.choice(["joints", "adl", "pose", "x", "plan_id", "goals", "", "ü"]): _junk_value(rng, depth + 1)
                for _ in range(rng.randint(0, 4))}
    return 1


def _doc_variant(rng: random.Random) -> tuple[dict, str]:
    base = dict(GOOD_PLAN)
    kind = rng.choice(["unknown_key", "wrong_type", "nan", "wrong_length", "two_goals", "no_goal", "unknown_adl",
                       "out_of_limit", "bad_quaternion", "bad_scene", "bad_payload_kg", "bad_seed", "junk"])
    if kind == "unknown_key":
        base["bogus_" + str(rng.randint(0, 99))] = _junk_value(rng)
    elif kind == "wrong_type":
        base[rng.choice(list(base))] = rng.choice(["abc", {"a": 1}, True, None, [["x"]]])
    elif kind == "nan":
        base["joints"] = [0.1, float(rng.choice(["nan", "inf", "-inf"])), 0, 0, 0, 0]
    elif kind == "wrong_length":
        base["joints"] = [0.1] * rng.choice([0, 1, 5, 7, 1000])
    elif kind == "two_goals":
        base["adl"] = "table_pick"
    elif kind == "no_goal":
        base.pop("joints")
    elif kind == "unknown_adl":
        base = {"adl": rng.choice(["nope", "table_pick;rm -rf", "x" * 200])}
    elif kind == "out_of_limit":
        base["joints"] = [0.0, 3.5, 0.0, 0.0, 0.0, 0.0]
    elif kind == "bad_quaternion":
        base = {"pose": {"position": [0.3, 0.0, 0.2], "quaternion_wxyz": rng.choice([[0, 0, 0, 0], [2, 0, 0, 0], [1e-7, 0, 0, 0]])}}
    elif kind == "bad_scene":
        base["scene"] = rng.choice(["/nonexistent.json", "/etc/passwd", "nope", "/" * 300, "x" * 5000])
    elif kind == "bad_payload_kg":
        base["payload_kg"] = rng.choice([-1, 21, 1e9, "1"])
    elif kind == "bad_seed":
        base["seed"] = rng.choice([-1, 2**40, 1.5, "1"])
    else:
        base = _junk_value(rng) if rng.random() < 0.5 else {"junk": _junk_value(rng)}
    return base, kind


def bad_request(rng: random.Random) -> tuple[str, bytes | None, str]:
    key = rng.choice(KEYS)
    r = rng.random()
    if r < 0.12:
        return key, bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 200))), "raw_bytes"
    if r < 0.22:
        s = json.dumps(GOOD_PLAN)
        return key, s[: rng.randint(1, len(s) - 1)].encode(), "truncated"
    if r < 0.225:
        return key, b'{"joints": [' + b"0," * (600_000) + b"0]}", "huge"
    if r < 0.30:
        d = rng.randint(1000, 50_000)
        return key, b'{"joints": ' + b"[" * d + b"]" * d + b"}", "deep_nesting"
    if r < 0.34:
        return key, b"", "empty"
    doc, kind = _doc_variant(rng)
    if key == "execute" and rng.random() < 0.5:
        doc = {"plan_id": rng.choice(["", "../x", "a" * 129, "zz", 5, None]), "connect": rng.choice([True, "yes"])}
        kind = "execute_bad_id"
    if key == "feasibility" and rng.random() < 0.5:
        doc = {"goals": rng.choice([[], [doc] * 300, [doc], "x", None])}
        kind = "feasibility_" + kind
    if key == "plans/x":
        key = "plans/" + rng.choice(["missing", "0" * 12, "a-b_c.d", "%20", "ü"])
    return key, json.dumps(doc, allow_nan=True).encode(), kind


def is_structured(doc) -> bool:
    if not isinstance(doc, dict):
        return False
    if doc.get("ok") is False:
        err = doc.get("error")
        return isinstance(err, dict) and isinstance(err.get("code"), str) and bool(SNAKE.match(err["code"])) \
            and isinstance(err.get("message"), str) and bool(err["message"])
    return "ok" in doc or "joint_names" in doc  # a trajectory file (plans/<id>) has no ok key


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def flood(connect: str, n: int, threads: int = 4, seed: int = 0, service_pid: int | None = None,
          timeout: float = 10.0, rss_every: int = 500) -> dict:
    """Send ``n`` bad requests from ``threads`` client sessions; every reply checked; RSS sampled."""
    from clients.client import Client

    results = Counter()
    categories = Counter()
    codes = Counter()
    bad: list = []
    latencies: list[float] = []
    rss: list[tuple[int, int]] = []
    lock = threading.Lock()
    done = [0]
    per = n // threads

    def worker(i: int) -> None:
        rng = random.Random(seed * 1000 + i)
        c = Client(connect=connect, timeout_s=timeout)
        try:
            for _ in range(per):
                key_s, payload, cat = bad_request(rng)
                t0 = time.monotonic()
                try:
                    replies = list(c.session.get(f"adl/{c.keys.arm}/{key_s}", payload=payload, timeout=timeout))
                except Exception as e:  # noqa: BLE001 - e.g. a key expression zenoh refuses locally
                    with lock:
                        results["refused_locally"] += 1
                        categories[cat] += 1
                    continue
                dt = time.monotonic() - t0
                ok = False
                code = None
                if len(replies) == 1 and replies[0].ok is not None:
                    try:
                        doc = json.loads(replies[0].ok.payload.to_bytes())
                        ok = is_structured(doc)
                        code = doc.get("error", {}).get("code") if doc.get("ok") is False else "ok"
                    except ValueError:
                        ok = False
                with lock:
                    categories[cat] += 1
                    latencies.append(dt)
                    codes[code] += 1
                    results["structured" if ok else "unstructured"] += 1
                    if not ok and len(bad) < 10:
                        bad.append((key_s, payload[:200] if payload else payload, len(replies)))
                    done[0] += 1
                    if service_pid and done[0] % rss_every == 0:
                        rss.append((done[0], rss_kib(service_pid)))
        finally:
            c.close()

    if service_pid:
        rss.append((0, rss_kib(service_pid)))
    ts = [threading.Thread(target=worker, args=(i,)) for i in range(threads)]
    t0 = time.monotonic()
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    wall = time.monotonic() - t0
    if service_pid:
        rss.append((done[0], rss_kib(service_pid)))
    lat = sorted(latencies) or [0.0]
    return {"requests": per * threads, "wall_s": round(wall, 2), "results": dict(results), "categories": dict(categories),
            "codes": dict(codes), "unstructured_examples": [repr(b) for b in bad],
            "latency_ms": {"p50": round(lat[len(lat) // 2] * 1e3, 2), "p99": round(lat[int(len(lat) * 0.99)] * 1e3, 2),
                           "max": round(lat[-1] * 1e3, 2)}, "rss_kib": rss}
