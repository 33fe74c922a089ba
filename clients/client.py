"""Typed Python client of the adl-motion zenoh service (docs/PROTOCOL.md).

    with Client() as c:                       # connects to tcp/127.0.0.1:7447
        plan = c.plan({"joints": [...], "seed": 1})
        ex = c.execute(plan["plan_id"])       # streaming starts
        final = ex.wait(timeout=30)           # the done / stopped / aborted event

Replies are the wire documents (dicts). An error reply raises ``ServiceError`` (``.code``,
``.message``, ``.doc``); no answer raises ``ServiceUnavailable`` (nobody serves the key, or the
service cannot be reached) or ``ServiceTimeout`` (the service did not answer in time).
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections import defaultdict
from dataclasses import dataclass
from typing import Any, Callable

import zenoh

from core.errors import AdlMotionError
from service.config import DEFAULT_ARM, DEFAULT_ARM_ID, DEFAULT_ENDPOINT, Keys, client_config

TERMINAL_EVENTS = frozenset({"done", "stopped", "aborted"})


def terminal_event(events) -> dict | None:
    """The first ``done``/``stopped``/``aborted`` among an execution's status events, or None."""
    return next((e for e in events if e.get("event") in TERMINAL_EVENTS), None)


class ServiceError(AdlMotionError):
    """The service answered with a structured error; ``to_dict`` is its reply as received (with its
    ``request_id``)."""

    def __init__(self, code: str, message: str, doc: dict | None = None):
        detail = (doc or {}).get("error", {}).get("detail")
        super().__init__(message, code, **(detail if isinstance(detail, dict) else {}))
        self.args = (f"[{code}] {message}",)
        self.doc = doc or {"ok": False, "error": {"code": code, "message": message}}

    def to_dict(self) -> dict[str, Any]:
        return self.doc


class ServiceUnavailable(ServiceError):
    def __init__(self, message: str):
        super().__init__("service_unavailable", message)


class ServiceTimeout(ServiceError):
    def __init__(self, message: str):
        super().__init__("timeout", message)


@dataclass(frozen=True)
class Execution:
    """A started execution; ``wait`` returns its terminal status event."""

    execution_id: str
    plan_id: str
    reply: dict[str, Any]
    client: "Client"

    def wait(self, timeout: float = 60.0) -> dict[str, Any]:
        return self.client.wait(self.execution_id, timeout)

    def events(self) -> list[dict[str, Any]]:
        return self.client.events(self.execution_id)


class Subscription:
    def __init__(self, sub):
        self._sub = sub

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001 - the session may be closed already
            pass


class Client:
    def __init__(self, connect: str | None = None, config_file: str | None = None, arm: str = DEFAULT_ARM,
                 timeout_s: float = 60.0, session: zenoh.Session | None = None):
        self.keys = Keys(arm)
        self.timeout_s = timeout_s
        self._endpoint = connect or DEFAULT_ENDPOINT
        self._own = session is None
        if session is None:
            try:
                session = zenoh.open(client_config(config_file, connect))
            except zenoh.ZError as e:
                raise ServiceUnavailable(f"cannot reach the adl-motion service at {self._endpoint} ({e}); start it with "
                                         "`adl-motion serve` or pass the right --connect endpoint") from None
        self.session = session
        self.replies_lost = 0  # idempotent queries asked again because their reply was lost (``request``)
        self._events: dict[str, list[dict]] = defaultdict(list)
        self._cond = threading.Condition()
        self._listeners: list[Callable[[dict], None]] = []
        self._status_sub = session.declare_subscriber(self.keys.status, self._on_status)
        # Presence: an execution this client starts stops if this token disappears (the process died or
        # its link broke: the user lost their STOP button). docs/PROTOCOL.md, "Client liveliness".
        self.client_id = uuid.uuid4().hex[:16]
        self._token = session.liveliness().declare_token(self.keys.alive_client(self.client_id))

    # -- requests ----------------------------------------------------------------------------
    def request(self, key: str, doc: dict | None = None, timeout: float | None = None, raw: bool = False,
                cancel: zenoh.CancellationToken | None = None, idempotent: bool = False):
        """One query; the reply document (or bytes with ``raw``). ``cancel.cancel()`` ends it early
        (it then raises ``ServiceUnavailable``).

        ``idempotent``: asking again gives the same answer (plan: the service's cache; fetch, feasibility,
        status). Such a query that ends with no reply while the service's liveliness token is present is
        asked once more: its reply was lost on the way (zenoh can deliver a query's final message before
        its reply, eclipse-zenoh/zenoh#1734), so the whole wait can be up to twice ``timeout``. Execute,
        stop and clear-fault are never asked twice."""
        timeout = self.timeout_s if timeout is None else timeout
        payload = None if doc is None else json.dumps(doc, allow_nan=False)
        t0 = time.monotonic()
        extra = {} if cancel is None else {"cancellation_token": cancel}
        replies = list(self.session.get(key, payload=payload, timeout=timeout, **extra))
        if not replies and idempotent and not (cancel is not None and cancel.is_cancelled) and self.service_alive():
            self.replies_lost += 1
            replies = list(self.session.get(key, payload=payload, timeout=timeout, **extra))
        if not replies:
            raise ServiceUnavailable(f"nobody serves {key}; is `adl-motion serve` running (arm {self.keys.arm!r})?")
        r = replies[0]
        if r.ok is None:
            msg = r.err.payload.to_string() if r.err is not None else "no reply"
            if "timeout" in msg.lower():
                raise ServiceTimeout(f"{key} did not answer within {timeout:.1f} s (waited "
                                     f"{time.monotonic() - t0:.1f} s); retry or raise the timeout")
            raise ServiceError("reply_error", msg)
        data = r.ok.payload.to_bytes()
        try:
            reply = json.loads(data)
        except ValueError:
            raise ServiceError("invalid_reply", f"{key} answered with non-JSON ({len(data)} bytes)") from None
        if isinstance(reply, dict) and reply.get("ok") is False:
            err = reply.get("error", {})
            raise ServiceError(err.get("code", "error"), err.get("message", ""), reply)
        return data if raw else reply

    def plan(self, request: dict[str, Any], timeout: float | None = None) -> dict[str, Any]:
        """A plan; without ``start`` it begins where the connected arm is (reply ``start_source``: ``arm``,
        ``home`` when no arm is connected, ``request``), docs/PROTOCOL.md."""
        return self.request(self.keys.plan, request, timeout, idempotent=True)

    def fetch(self, plan_id: str, timeout: float | None = None) -> dict[str, Any]:
        """The full trajectory file of a stored plan."""
        return self.request(self.keys.plan_key(plan_id), None, timeout, idempotent=True)

    def feasibility(self, goals: list[dict[str, Any]], timeout: float | None = None) -> dict[str, Any]:
        return self.request(self.keys.feasibility, {"goals": goals}, timeout, idempotent=True)

    def execute(self, plan_id: str, connect: bool = True, timeout: float = 5.0,
                on_client_loss: str = "stop", arm_id: str | None = None) -> Execution:
        """Start streaming (on ``arm_id``: needed when several arm controllers are present); by default the
        execution stops if this client disappears (``on_client_loss``)."""
        doc = {"plan_id": plan_id, "connect": connect, "client_id": self.client_id, "on_client_loss": on_client_loss}
        if arm_id is not None:
            doc["arm_id"] = arm_id
        reply = self.request(self.keys.execute, doc, timeout)
        return Execution(reply["execution_id"], plan_id, reply, self)

    def stop(self, reason: str | None = None, timeout: float = 2.0) -> dict[str, Any]:
        return self.request(self.keys.stop, {} if reason is None else {"reason": reason}, timeout)

    def clear_fault(self, arm_id: str = DEFAULT_ARM_ID, timeout: float = 2.0) -> dict[str, Any]:
        """Clear the fault of the arm controller ``arm_id`` (at rest only): its reply names the fault cleared.
        ``ServiceError`` ``arm_moving`` / ``arm_not_in_fault`` when refused, ``arm_absent`` when no controller answers."""
        key = self.keys.clear_fault(arm_id)
        try:
            return self.request(key, {}, timeout)
        except ServiceUnavailable:
            raise ServiceError("arm_absent", f"no arm controller answers on {key}; start it (`adl-motion sim-arm "
                               f"--arm-id {arm_id}`) or name the arm that faulted") from None

    def status(self, timeout: float = 2.0) -> dict[str, Any]:
        return self.request(self.keys.service_status, None, timeout, idempotent=True)

    def service_alive(self, timeout: float = 1.0) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(self.keys.alive_service, timeout=timeout))

    def arm_alive(self, timeout: float = 1.0) -> bool:
        return any(r.ok is not None for r in self.session.liveliness().get(self.keys.alive_arm("*"), timeout=timeout))

    # -- status events -----------------------------------------------------------------------
    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            ev = json.loads(sample.payload.to_bytes())
            eid = ev["execution_id"]
        except Exception:  # noqa: BLE001
            return
        ev["_recv"] = time.monotonic()
        with self._cond:
            self._events[eid].append(ev)
            self._cond.notify_all()
        for fn in list(self._listeners):
            try:
                fn(ev)
            except Exception:  # noqa: BLE001 - a listener's bug is not the client's
                pass

    def subscribe_status(self, callback: Callable[[dict[str, Any]], None]) -> Subscription:
        """Call ``callback(event)`` for every status event (from a zenoh thread: keep it short)."""
        self._listeners.append(callback)

        class _L:
            def undeclare(_self):
                if callback in self._listeners:
                    self._listeners.remove(callback)

        return Subscription(_L())

    def events(self, execution_id: str) -> list[dict[str, Any]]:
        with self._cond:
            return list(self._events.get(execution_id, []))

    def wait(self, execution_id: str, timeout: float = 60.0) -> dict[str, Any]:
        """Block until the execution's done / stopped / aborted event; ``ServiceTimeout`` otherwise."""
        end = time.monotonic() + timeout

        def terminal():
            return terminal_event(self._events.get(execution_id, []))

        with self._cond:
            while (ev := terminal()) is None:
                left = end - time.monotonic()
                if left <= 0:
                    raise ServiceTimeout(f"execution {execution_id} did not finish within {timeout:.1f} s")
                self._cond.wait(min(left, 0.5))
        return ev

    def close(self) -> None:
        for ent in (self._status_sub, self._token):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001
                pass
        if self._own:
            self.session.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
