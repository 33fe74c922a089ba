"""Bad input (issue 8 §2): every queryable and every CLI command, fuzzed; counts in docs/RELIABILITY.md.

Contract: every request gets a structured reply ({"ok": false, "error": {"code": snake_case, "message"}})
within a bounded time, the service keeps serving other clients, its memory stays flat.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core import requests as R
from core.errors import AdlMotionError
from harness.fuzzlib import GOOD_PLAN, flood, is_structured, rss_kib
from harness.procs import free_port, ready_client, service
from service import protocol as P

def FUZZ(n: int):
    return settings(derandomize=True, deadline=None, database=None, suppress_health_check=list(HealthCheck), max_examples=n)

# -- request documents (hypothesis) ------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=40))
json_values = st.recursive(scalars, lambda ch: st.lists(ch, max_size=8) | st.dictionaries(st.text(max_size=12), ch, max_size=6),
                           max_leaves=30)
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
joints = st.one_of(st.lists(floats, min_size=0, max_size=8), json_values)
pose = st.fixed_dictionaries({"position": st.lists(floats, min_size=2, max_size=4)},
                             optional={"quaternion_wxyz": st.lists(floats, min_size=3, max_size=5),
                                       "rpy": st.lists(floats, min_size=3, max_size=3), "extra": json_values})
goal_doc = st.fixed_dictionaries({}, optional={
    "id": json_values, "adl": st.one_of(st.sampled_from(["table_pick", "ground_pick", "nope", ""]), json_values),
    "pose": st.one_of(pose, json_values), "frame": st.one_of(st.sampled_from(["base", "wheelchair", "moon"]), json_values),
    "joints": joints, "payload_kg": st.one_of(floats, json_values), "scene": st.one_of(st.text(max_size=50), json_values),
    "start": joints, "seed": st.one_of(st.integers(-5, 2**40), json_values), "planner": json_values,
    "time_budget_s": st.one_of(floats, json_values), "unknown": json_values})
requests_by_model = {
    R.PlanRequest: goal_doc,
    R.FeasibilityRequest: st.fixed_dictionaries({}, optional={"goals": st.one_of(st.lists(goal_doc, max_size=4), json_values),
                                                              "x": json_values}),
    P.ExecuteRequest: st.fixed_dictionaries({}, optional={"plan_id": st.one_of(st.text(max_size=140), json_values),
                                                          "connect": json_values, "client_id": json_values,
                                                          "on_client_loss": json_values}),
    P.StopRequest: st.one_of(st.fixed_dictionaries({}, optional={"reason": json_values}), json_values),
    P.StatusRequest: json_values,
}
CODES = {"invalid_json", "invalid_request", "request_too_large"}
COUNTS: dict[str, int] = {}


@FUZZ(1500)
@given(model=st.sampled_from(list(requests_by_model)), data=st.data())
def test_every_request_document_is_parsed_or_refused_with_a_structured_error(model, data):
    doc = data.draw(requests_by_model[model])
    payload = json.dumps(doc, allow_nan=True).encode()
    try:
        req = P.parse(model, payload)
    except AdlMotionError as e:
        out = e.to_dict()
        assert is_structured(out) and out["error"]["code"] in CODES, out
        COUNTS["refused"] = COUNTS.get("refused", 0) + 1
        return
    COUNTS["accepted"] = COUNTS.get("accepted", 0) + 1
    dumped = R.planner_document(req)  # what reaches a worker: finite numbers only, known keys only
    json.dumps(dumped, allow_nan=False)


@FUZZ(1000)
@given(raw=st.one_of(st.binary(max_size=300), st.text(max_size=300).map(str.encode)))
def test_raw_bytes_never_escape_the_parser(raw):
    for model in requests_by_model:
        try:
            P.parse(model, raw)
        except AdlMotionError as e:
            assert is_structured(e.to_dict())


def test_truncated_huge_and_deep_payloads():
    s = json.dumps(GOOD_PLAN).encode()
    for i in range(1, len(s)):
        with pytest.raises(AdlMotionError) as e:
            P.parse(R.PlanRequest, s[:i])
        assert e.value.to_dict()["error"]["code"] in CODES
    for payload, code in ((b"[" * 200_000, "invalid_json"), (b'{"joints": ' + b"[" * 3000 + b"]" * 3000 + b"}", "invalid_json"),
                          (b"{\"a\": \"" + b"x" * (2 << 20) + b"\"}", "request_too_large"), (b'{"joints": [NaN, 0, 0, 0, 0, 0]}', "invalid_request"),
                          (b'{"joints": [1e999, 0, 0, 0, 0, 0]}', "invalid_request")):
        with pytest.raises(AdlMotionError) as e:
            P.parse(R.PlanRequest, payload)
        assert e.value.to_dict()["error"]["code"] == code


# -- the live service ----------------------------------------------------------------------------
@pytest.mark.e2e
def test_10k_bad_requests_all_structured_service_keeps_serving_memory_flat(tmp_path):
    port = free_port()
    with service(tmp_path, port, workers=1, queue=8) as svc:
        good = ready_client(port, arm=False)
        stop = threading.Event()
        served = {"ok": 0, "failed": []}

        def other_client():
            i = 0
            while not stop.is_set():
                try:
                    assert good.status()["ok"]
                    good.plan({"joints": [0.01 * (i % 50), 0, 0, 0, 0, 0], "seed": i}, timeout=20)
                    served["ok"] += 1
                except Exception as e:  # noqa: BLE001
                    if getattr(e, "code", None) != "busy":
                        served["failed"].append(repr(e))
                i += 1
                time.sleep(0.05)

        t = threading.Thread(target=other_client)
        t.start()
        try:
            r = flood(f"tcp/127.0.0.1:{port}", 10_000, threads=4, service_pid=svc.pid, timeout=10)
        finally:
            stop.set()
            t.join(30)
        rss = r["rss_kib"]
        warm = next(v for n, v in rss if n >= 2000)
        growth = (rss[-1][1] - warm) / 1024
        print(f"\n10k bad requests: {r['results']} in {r['wall_s']} s, latency {r['latency_ms']}; codes {r['codes']}; "
              f"RSS {rss[0][1] / 1024:.0f} -> {warm / 1024:.1f} MiB after 2k -> {rss[-1][1] / 1024:.1f} MiB "
              f"(+{growth:.2f} MiB over 8k); other client: {served['ok']} plans ok, failures {served['failed'][:3]}")
        assert r["results"].get("structured") == r["requests"] == 10_000, r["unstructured_examples"]
        assert r["latency_ms"]["max"] < 10_000
        assert growth < 8.0, rss
        assert served["ok"] > 10 and not served["failed"]
        assert svc.poll() is None and good.status()["ok"]
        good.close()


def _scene_files(tmp):
    cases = {
        "not_json.json": "{bodies: [",
        "list.json": "[1, 2, 3]",
        "no_bodies.json": '{"frame": "base"}',
        "bad_shape.json": '{"frame": "base", "bodies": [{"name": "b", "shape": "torus", "size": [1], "pose": {"position": [0,0,0], "quaternion_wxyz": [1,0,0,0]}}]}',
        "neg_size.json": '{"frame": "base", "bodies": [{"name": "b", "shape": "box", "size": [-1, 1, 1], "pose": {"position": [0,0,0], "quaternion_wxyz": [1,0,0,0]}}]}',
        "nan_size.json": '{"frame": "base", "bodies": [{"name": "b", "shape": "sphere", "size": [NaN], "pose": {"position": [0,0,0], "quaternion_wxyz": [1,0,0,0]}}]}',
        "short_pos.json": '{"frame": "base", "bodies": [{"name": "b", "shape": "sphere", "size": [0.1], "pose": {"position": [0,0], "quaternion_wxyz": [1,0,0,0]}}]}',
        "wrong_frame.json": '{"frame": "mars", "bodies": []}',
        "binary.json": "\u0000\u00ff\u00fe",
    }
    out = []
    for name, text in cases.items():
        p = tmp / name
        p.write_text(text, errors="surrogateescape")
        out.append(str(p))
    return out + [str(tmp), "/nonexistent/scene.json", "no_such_scene"]


SEMANTIC = [
    {"adl": "no_such_adl"}, {"adl": "table_pick", "payload_kg": 19.5},
    {"pose": {"position": [3.0, 3.0, 3.0], "rpy": [0, 0, 0]}},  # unreachable
    {"pose": {"position": [0.3, 0.0, 0.2], "quaternion_wxyz": [2.0, 0.0, 0.0, 0.0]}},  # non-unit
    {"pose": {"position": [0.3, 0.0, 0.2], "quaternion_wxyz": [1e-7, 0.0, 0.0, 0.0]}},
    {"joints": [0.0, 3.0, 0.0, 0.0, 0.0, 0.0]},  # out of limits
    {"joints": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "start": [9.0, 0, 0, 0, 0, 0]},
    {"joints": [0.0, 2.0, -3.8, 0.0, 0.0, 0.0]},  # folded onto itself
    {"joints": [0.0, 1.6, -0.2, 0.0, 0.0, 0.0]},  # into the wheelchair / floor
    {"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "planner": "no_such_planner"},
    {"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "time_budget_s": 1e-9},
    {"pose": {"position": [0.3, 0.0, 0.2], "rpy": [0, 0, 0]}, "frame": "wheelchair"},
]


@pytest.mark.e2e
def test_semantically_bad_goals_and_scene_files_with_the_real_planner(tmp_path):
    """Unknown ADL, unreachable / self-intersecting / out-of-limit goals, non-unit quaternions, bad scene files."""
    port = free_port()
    reqs = SEMANTIC + [{"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "scene": s} for s in _scene_files(tmp_path)]
    with service(tmp_path, port, workers=1, factory="planner.api:Planner"):
        c = ready_client(port, arm=False, timeout=90)
        outcomes = []
        try:
            for doc in reqs:
                t0 = time.monotonic()
                replies = list(c.session.get(c.keys.plan, payload=json.dumps(doc), timeout=60))
                dt = time.monotonic() - t0
                assert len(replies) == 1 and replies[0].ok is not None, (doc, replies)
                out = json.loads(replies[0].ok.payload.to_bytes())
                assert is_structured(out), (doc, out)
                outcomes.append((out.get("error", {}).get("code", "ok"), round(dt, 2)))
                assert dt < 60
            goals = [{"id": str(i), **{k: v for k, v in d.items() if k in ("adl", "pose", "joints", "frame", "payload_kg",
                                                                           "scene", "start")}} for i, d in enumerate(reqs)]
            raw = list(c.session.get(c.keys.feasibility, payload=json.dumps({"goals": goals}), timeout=120))
            assert is_structured(json.loads(raw[0].ok.payload.to_bytes()))  # one schema-invalid goal refuses the batch
            feas = c.request(c.keys.feasibility, {"goals": [{"id": "a", "joints": [0.0, 3.0, 0, 0, 0, 0]},
                                                            {"id": "b", "joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6]}]}, timeout=120)
            assert feas["ok"] and [r["feasible"] for r in feas["results"]] == [False, True]
            print(f"\nsemantic cases: {outcomes}")
            assert sum(code == "internal_error" for code, _ in outcomes) == 0
            assert c.plan({"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "seed": 1})["ok"]  # still serving
        finally:
            c.close()


# -- the CLI ---------------------------------------------------------------------------------------
CLI_COMMANDS = {
    "fk": ["--joints", "--deg", "--tcp"],
    "ik": ["--position", "--rpy", "--quaternion", "--deg", "--all", "--seed", "--mm"],
    "check": ["--joints", "--scene", "--deg"],
    "adls": [],
    "model": [],
    "plan": ["--adl", "--goal-joints", "--goal-position", "--goal-rpy", "--start-joints", "--payload-kg", "--scene",
             "--seed", "--out", "--deg"],
    "feasibility": ["--workers", "--scene"],
    "export-scene": ["--scene", "--frame", "--out"],
    "export-urdf": ["--out"],
    "serve": ["--workers", "--queue", "--listen", "--heartbeat-ms"],
    "sim-arm": ["--q0", "--watchdog-cycles", "--scene"],
}
TOKENS = ["nan", "inf", "-inf", "1e309", "-1", "0", "3.5", "abc", "", "999999", "table_pick", "default", "/nonexistent",
          "--", "-x", "0.3", "0.1", "1", "2", "tcp/0.0.0.0:1", "wheelchair", "\x00"]


def _dead_port() -> int:
    return free_port()  # nothing listens there


def _bad_goal_file(factory):
    p = factory.getbasetemp() / "bad_goals.yaml"
    p.write_text("goals:\n  - {id: a, joints: [0, 0, nan, 0, 0]}\n  - {id: b, adl: nope}\n  - [1, 2\n")
    return p


@FUZZ(250)
@given(cmd=st.sampled_from(sorted(CLI_COMMANDS)), data=st.data())
def test_cli_commands_answer_one_structured_json_object(cmd, data, tmp_path_factory):
    from clients.cli import main

    flags = CLI_COMMANDS[cmd]
    argv = [cmd, "--json"]
    for _ in range(data.draw(st.integers(0, 4))):
        if flags and data.draw(st.booleans()):
            argv.append(data.draw(st.sampled_from(flags)))
        argv += data.draw(st.lists(st.sampled_from(TOKENS), max_size=3))
    if cmd in ("serve", "sim-arm"):  # values are checked before anything starts; never start one from the fuzzer
        argv += ["--wait", "0.2"] if cmd == "sim-arm" else []
        argv += ["--bogus-flag"] if cmd == "serve" else ["--connect", f"tcp/127.0.0.1:{_dead_port()}"]
    if cmd == "feasibility":  # without a file it runs the whole default goal set (minutes): give it a bad one
        argv.insert(1, data.draw(st.sampled_from(["/nonexistent.yaml", str(_bad_goal_file(tmp_path_factory))])))
        argv += ["--workers", "1"]
    if cmd in ("export-urdf", "export-scene") and "--out" not in argv:
        # without --out these print the document itself (URDF XML), not a JSON reply: reported in docs/RELIABILITY.md
        argv += ["--out", "x"]
    if "--out" in argv and argv.index("--out") + 1 < len(argv):
        i = argv.index("--out")
        argv[i + 1] = str(tmp_path_factory.mktemp("cli") / "out.json")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(argv)
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    assert len(lines) == 1, (argv, buf.getvalue()[:500])
    doc = json.loads(lines[0])
    assert is_structured(doc), (argv, doc)
    if doc.get("ok") is False:
        assert rc == 2 and doc["error"]["code"] != "internal_error", (argv, doc)
    COUNTS[f"cli_{'ok' if doc.get('ok', True) else 'error'}"] = COUNTS.get(f"cli_{'ok' if doc.get('ok', True) else 'error'}", 0) + 1
    assert not any(isinstance(v, float) and not math.isfinite(v) for v in [doc.get("duration_s", 0.0)])
