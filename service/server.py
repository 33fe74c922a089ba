"""``adl-motion serve``: the zenoh service (docs/PROTOCOL.md).

Every query handler validates, answers or hands work to the worker pool, and returns; nothing a
request contains can raise out of a handler (the service never dies of a request). One JSON log
line per request on stderr: ``{"request_id", "key", "outcome", "ms", ...}``.
"""

from __future__ import annotations

import json
import logging
import re
import signal
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any, Callable

import zenoh

from planner.errors import AdlMotionError, InvalidInput

from . import protocol as P
from .config import DEFAULT_ARM, INSTANCE_ID_RE, Keys, boost_priority, new_instance_id, service_config
from .executor import Executor, ExecutorConfig
from .plan_store import PlanStore, StoredPlan
from .workers import DEFAULT_FACTORY, Busy, WorkerPool

log = logging.getLogger("adl_motion.service")
VERSION = "0.1.0"


@dataclass(frozen=True)
class ServerOptions:
    config_file: str | None = None
    listen: str | None = None
    workers: int = 1
    queue_max: int = 8
    arm: str = DEFAULT_ARM
    planner_factory: str = DEFAULT_FACTORY
    max_plans: int = 64
    executor: ExecutorConfig = ExecutorConfig()
    instance_id: str | None = None  # default: new_instance_id()


def _dumps(doc: dict) -> str:
    return json.dumps(doc, allow_nan=False, separators=(",", ":"))


class Server:
    def __init__(self, opts: ServerOptions | None = None):
        self.opts = opts or ServerOptions()
        self.keys = Keys(self.opts.arm)
        self.instance_id = self.opts.instance_id or new_instance_id()
        if not re.fullmatch(INSTANCE_ID_RE, self.instance_id):
            raise InvalidInput(f"instance id {self.instance_id!r} must match {INSTANCE_ID_RE} (one key chunk)",
                               code="invalid_arguments", field="instance_id")
        self.store = PlanStore(max_plans=self.opts.max_plans)
        self.started = time.time()
        self.requests = 0
        self._entities: list[Any] = []
        self.pool = WorkerPool(self.opts.workers, self.opts.queue_max, self.opts.planner_factory)
        try:
            self.session = zenoh.open(service_config(self.opts.config_file, self.opts.listen))
        except Exception as e:
            self.pool.close()
            raise AdlMotionError(f"cannot open the zenoh session ({str(e).splitlines()[0][:300]}); check --listen / "
                                 "--config (is the port in use? are the certificate paths right?)",
                                 code="zenoh_open_failed") from None
        self.executor = Executor(self.session, self.keys, config=self.opts.executor, on_event=self._log_event)
        k = self.keys
        iid = self.instance_id
        routes = [(k.plan, self._plan), (k.plans, self._fetch), (k.feasibility, self._feasibility),
                  (k.execute, self._execute), (k.stop, self._stop), (k.service_status, self._status),
                  # the same planning queryables under this instance's own keys: through a router, where every
                  # instance shares the keys above, a fan-out client addresses one instance by these
                  (k.instance(iid, "plan"), self._plan), (k.instance(iid, "feasibility"), self._feasibility),
                  (k.instance(iid, "service/status"), self._status)]
        for key, handler in routes:
            self._entities.append(self.session.declare_queryable(key, self._guard(key, handler)))
        ll = self.session.liveliness()
        self._tokens = [ll.declare_token(k.alive_service), ll.declare_token(k.alive_instance(iid))]

    # -- plumbing ----------------------------------------------------------------------------
    def _guard(self, key: str, handler: Callable[[zenoh.Query, str], Any]):
        def on_query(query: zenoh.Query) -> None:
            rid = uuid.uuid4().hex[:10]
            self.requests += 1
            t0 = time.perf_counter()
            try:
                handler(query, rid)
            except AdlMotionError as e:
                self._reply(query, rid, key, e.to_dict(), t0)
            except Exception as e:  # noqa: BLE001 - a request never takes the service down
                log.exception("handler %s failed", key)
                self._reply(query, rid, key, {"ok": False, "error": {
                    "code": "internal_error", "message": f"{type(e).__name__}: {e}; report it with request_id {rid}"}}, t0)
        return on_query

    def _reply(self, query: zenoh.Query, rid: str, key: str, doc: dict | bytes, t0: float, **log_extra) -> None:
        try:
            qkey = str(query.key_expr)
        except Exception:  # noqa: BLE001 - already answered and dropped
            return
        reply_key = qkey if "*" not in qkey else key
        try:
            if isinstance(doc, bytes):
                query.reply(reply_key, doc)
                outcome = "ok"
            else:
                doc = {**doc, "request_id": rid}
                query.reply(reply_key, _dumps(doc))
                outcome = "ok" if doc.get("ok", True) else doc["error"]["code"]
        except Exception as e:  # noqa: BLE001 - e.g. the querier timed out and left
            outcome = f"reply_failed:{type(e).__name__}"
        finally:
            try:
                query.drop()
            except Exception:  # noqa: BLE001
                pass
        self._log({"request_id": rid, "key": qkey, "outcome": outcome,
                   "ms": round((time.perf_counter() - t0) * 1e3, 3), **log_extra})

    @staticmethod
    def _log(doc: dict) -> None:
        log.info(_dumps({"ts": round(time.time(), 3), **doc}))

    def _log_event(self, ev: dict) -> None:
        if ev["event"] != "progress":
            self._log({"event": ev["event"], "execution_id": ev["execution_id"],
                       **{k: ev[k] for k in ("reason", "final_error_rad", "timing") if k in ev}})

    @staticmethod
    def _payload(query: zenoh.Query) -> bytes | None:
        return None if query.payload is None else query.payload.to_bytes()

    # -- handlers ----------------------------------------------------------------------------
    def _plan(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.PlanRequest, self._payload(query))
        doc = P.planner_document(req)
        req_key = json.dumps(doc, sort_keys=True)
        hit = self.store.lookup_request(req_key)
        if hit is not None:  # a repeated request: the same plan (planning is seeded, deterministic)
            self._reply(query, rid, self.keys.plan, {**hit.summary, "cached": True}, t0, plan_id=hit.plan_id)
            return

        def done(out: dict) -> None:
            summary = out["summary"]
            if summary.get("ok") and "trajectory_json" in out:
                plan = StoredPlan(plan_id=summary["plan_id"], summary=summary, trajectory_json=out["trajectory_json"],
                                  t=out["t"], q=out["q"], qd=out["qd"], qdd=out["qdd"], dt=out.get("dt", 0.004),
                                  meta=out.get("meta", {}))
                self.store.put(plan, req_key)
            self._reply(query, rid, self.keys.plan, summary, t0, plan_id=summary.get("plan_id"),
                        queue_ms=round(out.get("queue_ms", 0.0), 2))

        self.pool.submit("plan", doc, done)

    def _fetch(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        key = str(query.key_expr)
        prefix = self.keys.plan_key("")
        plan_id = key[len(prefix):] if key.startswith(prefix) else ""
        if not plan_id or "*" in plan_id or "/" in plan_id:
            raise InvalidInput(f"query {prefix}<plan_id> with one concrete plan_id (got {key!r})", code="invalid_key")
        plan = self.store.get(plan_id)
        if plan is None:
            raise InvalidInput(f"no plan {plan_id!r} in the store (it may have been evicted: the store keeps the "
                               f"{self.store.max_plans} most recent); plan it again", code="unknown_plan")
        self._reply(query, rid, key, plan.trajectory_json, t0, plan_id=plan_id, bytes=len(plan.trajectory_json))

    def _feasibility(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.FeasibilityRequest, self._payload(query))
        self.pool.submit("feasibility", P.planner_document(req),
                         lambda out: self._reply(query, rid, self.keys.feasibility, out["summary"], t0))

    def _execute(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.ExecuteRequest, self._payload(query))
        plan = self.store.get(req.plan_id)
        if plan is None:
            raise InvalidInput(f"no plan {req.plan_id!r} in the store; plan it first (adl/{self.opts.arm}/plan)",
                               code="unknown_plan")
        reply = self.executor.execute(plan, connect=req.connect, client_id=req.client_id,
                                      on_client_loss=req.on_client_loss)
        self._reply(query, rid, self.keys.execute, reply, t0, plan_id=req.plan_id,
                    execution_id=reply.get("execution_id"))

    def _stop(self, query: zenoh.Query, rid: str) -> None:
        # Stop first, validate after: a malformed stop request still stops the arm.
        t0 = time.perf_counter()
        warning = None
        reason = None
        try:
            reason = P.parse(P.StopRequest, self._payload(query)).reason
        except InvalidInput as e:
            warning = f"request ignored ({e.message}); stopped anyway"
        reply = self.executor.stop(reason or "stop requested")
        if warning:
            reply["warning"] = warning
        self._reply(query, rid, self.keys.stop, reply, t0, execution_id=reply.get("execution_id"))

    def status(self) -> dict[str, Any]:
        return {"ok": True, "service": "adl-motion", "version": VERSION, "arm": self.opts.arm, "instance_id": self.instance_id,
                "uptime_s": round(time.time() - self.started, 3), "requests": self.requests,
                "plans_stored": len(self.store), "workers": self.pool.stats(), **self.executor.status()}

    def _status(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        P.parse(P.StatusRequest, self._payload(query))
        self._reply(query, rid, self.keys.service_status, self.status(), t0)

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.executor.close()  # stops any motion first
        finally:
            for ent in self._entities:
                try:
                    ent.undeclare()
                except Exception:  # noqa: BLE001
                    pass
            for tok in self._tokens:
                try:
                    tok.undeclare()
                except Exception:  # noqa: BLE001
                    pass
            self.pool.close()
            self.session.close()


def configure_logging() -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("adl_motion")
    root.handlers[:] = [handler]
    root.setLevel(logging.INFO)
    root.propagate = False


def serve(opts: ServerOptions, ready: Callable[[Server], None] | None = None, stop_event: threading.Event | None = None) -> int:
    """Run until SIGINT/SIGTERM (or ``stop_event``); stops any motion before exiting."""
    configure_logging()
    # The streamer shares the interpreter with the zenoh callbacks; a short switch interval
    # bounds how long any other thread can keep it from its 4 ms deadline.
    sys.setswitchinterval(0.0005)
    boost_priority()
    stop_event = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop_event.set())
    server = Server(opts)
    log.info(_dumps({"event": "serving", "arm": opts.arm, "instance_id": server.instance_id, "listen": opts.listen or "config/default",
                     "workers": opts.workers, "queue_max": opts.queue_max, "planner": opts.planner_factory}))
    if ready:
        ready(server)
    try:
        while not stop_event.wait(0.5):
            pass
    finally:
        server.close()
        log.info(_dumps({"event": "shutdown"}))
    return 0


__all__ = ["Server", "ServerOptions", "serve"]
