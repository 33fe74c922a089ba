"""Every error code the product can raise is an ``ErrorCode`` (core/errors.py), read from the source
itself; the wire form of a failure stays the one of docs/PROTOCOL.md."""

from __future__ import annotations

import ast
import json
import pickle
from pathlib import Path

from core.errors import AdlMotionError, ErrorCode, Failure, Infeasible, InvalidInput, error_dict

ROOT = Path(__file__).resolve().parent.parent
PRODUCT = ("core", "collision_models", "planner", "service", "clients")
# Calls whose first positional argument is an error code (errors, and the helpers that build one).
CODE_FIRST = {"StartRefused", "ServiceError", "error_dict", "error_reply", "Failure", "_error", "_err"}


def _code_value(node) -> str | None:
    """The code a node writes: a string literal, or an ``ErrorCode.NAME`` member (its value)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "ErrorCode":
        return ErrorCode[node.attr].value
    return None


def _codes_in_source() -> dict[str, str]:
    """Every code the source passes to an error, as a literal or an ``ErrorCode`` member: ``code="..."``, a kind's ``code = "..."``,
    the first argument of the calls in CODE_FIRST and of an error's ``super().__init__("...")``, and
    the ``code`` of an error document written as a dict literal."""
    found: dict[str, str] = {}
    for pkg in PRODUCT:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            where = str(path.relative_to(ROOT))
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Call):
                    for kw in node.keywords:
                        if kw.arg == "code" and (v := _code_value(kw.value)) is not None:
                            found.setdefault(v, where)
                    fn = node.func
                    name = fn.id if isinstance(fn, ast.Name) else fn.attr if isinstance(fn, ast.Attribute) else ""
                    is_super = (name == "__init__" and isinstance(fn, ast.Attribute) and isinstance(fn.value, ast.Call)
                                and isinstance(fn.value.func, ast.Name) and fn.value.func.id == "super")
                    if (name in CODE_FIRST or is_super) and node.args:
                        v = _code_value(node.args[0])
                        if v is not None and v.isidentifier() and v.islower():
                            found.setdefault(v, where)
                elif isinstance(node, ast.Dict):  # an error document written out: {"code": ..., "message": ...}
                    keys = [k.value for k in node.keys if isinstance(k, ast.Constant)]
                    if "code" in keys and "message" in keys:
                        v = _code_value(node.values[keys.index("code")]) if None not in node.keys else None
                        if v is not None:
                            found.setdefault(v, where)
                elif isinstance(node, ast.ClassDef):
                    for stmt in node.body:
                        if (isinstance(stmt, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "code" for t in stmt.targets)
                                and (v := _code_value(stmt.value)) is not None):
                            found.setdefault(v, where)
    return found


def test_the_scan_sees_the_codes_of_every_layer():
    codes = _codes_in_source()
    # one from each place the scan looks (a keyword, a kind's default, a positional code, super())
    assert {"invalid_request", "busy", "arm_moving", "timeout", "no_path", "planner_unavailable"} <= set(codes), sorted(codes)


def test_every_code_in_the_source_is_an_error_code():
    known = {c.value for c in ErrorCode}
    unknown = {c: where for c, where in _codes_in_source().items() if c not in known}
    assert not unknown, f"codes missing from core.errors.ErrorCode: {unknown}"


def test_the_verifiers_reasons_are_error_codes():
    from planner.verification import REASONS

    assert set(REASONS) - {"ok"} <= {c.value for c in ErrorCode}


def test_a_code_from_elsewhere_is_reported_as_it_came():
    """A newer service's code reaches a client as it is: reporting an error never fails itself."""
    f = Failure("a_newer_code", "x")
    assert f.code == "a_newer_code" and not isinstance(f.code, ErrorCode)
    assert f.to_dict() == {"ok": False, "error": {"code": "a_newer_code", "message": "x"}}
    assert Failure("no_path", "x").code is ErrorCode.NO_PATH


def test_the_wire_form():
    e = Infeasible("joint 2 over its torque", code="torque_limit", joint=2, needed_nm=31.5)
    doc = e.to_dict()
    assert doc == {"ok": False, "error": {"code": "torque_limit", "message": "joint 2 over its torque",
                                          "detail": {"joint": 2, "needed_nm": 31.5}}}
    assert type(doc["error"]["code"]) is str and json.loads(json.dumps(doc)) == doc
    assert e.code == ErrorCode.TORQUE_LIMIT == "torque_limit" and e.detail == {"joint": 2, "needed_nm": 31.5}
    assert InvalidInput("bad").to_dict() == {"ok": False, "error": {"code": "invalid_input", "message": "bad"}}
    assert error_dict("busy", "later") == {"ok": False, "error": {"code": "busy", "message": "later"}}


def test_a_failure_placed_at_its_segment_keeps_what_it_knew():
    f = Failure("collision", "lift collides", facts={"bodies": ["phone", "head"]})
    at = f.at(stage="verify", segment="lift")
    assert (at.stage, at.segment, at.code, at.facts) == ("verify", "lift", "collision", {"bodies": ["phone", "head"]})
    assert at.at(segment="other").segment == "lift" and f.segment is None  # a new value; the first place stays
    err = AdlMotionError.of(at)
    assert err.to_dict()["error"] == {"code": "collision", "message": "lift collides",
                                      "detail": {"bodies": ["phone", "head"]}, "segment": "lift"}
    assert isinstance(Infeasible.of(at), Infeasible) and Infeasible.of(at).failure == at


def test_errors_cross_processes_whole():
    e = pickle.loads(pickle.dumps(Infeasible("no path", code="no_path", planner="RRTConnect")))
    assert isinstance(e, Infeasible) and e.to_dict()["error"] == {"code": "no_path", "message": "no path",
                                                                  "detail": {"planner": "RRTConnect"}}


def test_the_services_and_the_clients_errors_are_the_one_kind():
    """StartRefused (service) and ServiceError (client) are AdlMotionErrors: one except clause, one
    wire form; a ServiceError's to_dict is the reply as the service sent it."""
    from clients.client import ServiceError, ServiceTimeout, ServiceUnavailable
    from service.executor import StartRefused

    refused = StartRefused("arm_moving", "the arm is moving; wait until it is at rest and retry", arm_id="arm0")
    assert isinstance(refused, AdlMotionError) and refused.code is ErrorCode.ARM_MOVING
    assert refused.to_dict() == {"ok": False, "error": {"code": "arm_moving", "message": refused.message,
                                                        "detail": {"arm_id": "arm0"}}}
    reply = {"ok": False, "error": {"code": "busy", "message": "queue full", "detail": {"retry_after_s": 0.5}},
             "request_id": "r1"}
    e = ServiceError("busy", "queue full", reply)
    assert isinstance(e, AdlMotionError) and e.to_dict() is reply and e.detail == {"retry_after_s": 0.5}
    assert str(e) == "[busy] queue full" and e.code is ErrorCode.BUSY
    assert isinstance(ServiceUnavailable("nobody"), AdlMotionError) and ServiceTimeout("slow").code == "timeout"
    # a newer service's code reaches the caller as sent
    assert ServiceError("a_newer_code", "x", {"ok": False, "error": {"code": "a_newer_code", "message": "x"}}).code == "a_newer_code"
