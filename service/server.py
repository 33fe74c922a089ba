"""``adl-motion serve``: the zenoh service (docs/PROTOCOL.md).

Two processes (and the planning workers): this one holds the plan store and answers plan, plans,
feasibility, execute and service/status; the streamer (``service/streamer.py``) owns the configured
zenoh session, the 250 Hz stream and ``stop``. Every query handler validates, answers or hands work to the worker pool, and returns; nothing a
request contains can raise out of a handler (the service never dies of a request). One JSON log
line per request on stderr: ``{"request_id", "key", "outcome", "ms", ...}``.
"""

from __future__ import annotations

import json
import logging
import re
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import zenoh

from planner.errors import AdlMotionError, InvalidInput

from . import protocol as P
from .config import DEFAULT_ARM, INSTANCE_ID_RE, Keys, boost_priority, new_instance_id
from .executor import ExecutorConfig
from .plan_store import PlanStore, StoredPlan
from .queries import configure_logging, dumps, guarded, payload, reply
from .streamer import Streamer, StreamerOptions, core_client_config
from .workers import DEFAULT_FACTORY, DaskFeasibility, WorkerPool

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
    dask: str | None = None  # feasibility queries on this Dask cluster ("local" or tcp://host:8786) instead of the pool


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
        self.dask = None
        if self.opts.dask:
            try:
                self.dask = DaskFeasibility(self.opts.dask, self.opts.workers, self.opts.queue_max)
            except BaseException:
                self.pool.close()
                raise
        # The streamer process owns the configured zenoh session (the arm and clients connect to it) and
        # the 250 Hz stream; this process reaches zenoh through it, as a client on a private unix socket.
        try:
            self.streamer = Streamer(StreamerOptions(arm=self.opts.arm, config_file=self.opts.config_file,
                                                     listen=self.opts.listen, executor=self.opts.executor))
        except Exception:
            self._close_engines()
            raise
        try:
            self.session = zenoh.open(core_client_config(self.streamer.endpoint))
        except Exception as e:
            self.streamer.close()
            self._close_engines()
            raise AdlMotionError(f"cannot reach the streamer's core socket ({str(e).splitlines()[0][:300]})",
                                 code="zenoh_open_failed") from None
        k = self.keys
        iid = self.instance_id
        routes = [(k.plan, self._plan), (k.plans, self._fetch), (k.feasibility, self._feasibility),
                  (k.execute, self._execute), (k.service_status, self._status),  # stop: the streamer's own
                  # the same planning queryables under this instance's own keys: through a router, where every
                  # instance shares the keys above, a fan-out client addresses one instance by these
                  (k.instance(iid, "plan"), self._plan), (k.instance(iid, "feasibility"), self._feasibility),
                  (k.instance(iid, "service/status"), self._status)]
        for key, handler in routes:
            self._entities.append(self.session.declare_queryable(key, guarded(key, handler, self._count)))
        ll = self.session.liveliness()
        self._tokens = [ll.declare_token(k.alive_service), ll.declare_token(k.alive_instance(iid))]

    # -- plumbing ----------------------------------------------------------------------------
    def _count(self) -> None:
        self.requests += 1

    # -- handlers ----------------------------------------------------------------------------
    def _plan(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.PlanRequest, payload(query))
        doc = P.planner_document(req)
        req_key = json.dumps(doc, sort_keys=True)
        hit = self.store.lookup_request(req_key)
        if hit is not None:  # a repeated request: the same plan (planning is seeded, deterministic)
            reply(query, rid, self.keys.plan, {**hit.summary, "cached": True}, t0, plan_id=hit.plan_id)
            return

        def done(out: dict) -> None:
            summary = out["summary"]
            if summary.get("ok") and "trajectory_json" in out:
                plan = StoredPlan(plan_id=summary["plan_id"], summary=summary, trajectory_json=out["trajectory_json"],
                                  t=out["t"], q=out["q"], qd=out["qd"], qdd=out["qdd"], dt=out.get("dt", 0.004),
                                  meta=out.get("meta", {}))
                self.store.put(plan, req_key)
            reply(query, rid, self.keys.plan, summary, t0, plan_id=summary.get("plan_id"),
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
        reply(query, rid, key, plan.trajectory_json, t0, plan_id=plan_id, bytes=len(plan.trajectory_json))

    def _feasibility(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.FeasibilityRequest, payload(query))
        done = lambda out: reply(query, rid, self.keys.feasibility, out["summary"], t0)  # noqa: E731
        (self.dask or self.pool).submit("feasibility", P.planner_document(req), done)

    def _execute(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.ExecuteRequest, payload(query))
        plan = self.store.get(req.plan_id)
        if plan is None:
            raise InvalidInput(f"no plan {req.plan_id!r} in the store; plan it first (adl/{self.opts.arm}/plan)",
                               code="unknown_plan")
        out = self.streamer.execute(plan, connect=req.connect, client_id=req.client_id,
                                    on_client_loss=req.on_client_loss)
        reply(query, rid, self.keys.execute, out, t0, plan_id=req.plan_id, execution_id=out.get("execution_id"))

    def status(self) -> dict[str, Any]:
        return {"ok": True, "service": "adl-motion", "version": VERSION, "arm": self.opts.arm, "instance_id": self.instance_id,
                "uptime_s": round(time.time() - self.started, 3), "requests": self.requests,
                "plans_stored": len(self.store), "workers": self.pool.stats(),
                **({"dask": self.dask.stats()} if self.dask else {}), **self.streamer.status()}

    def _status(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        P.parse(P.StatusRequest, payload(query))
        reply(query, rid, self.keys.service_status, self.status(), t0)

    # -- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        for ent in (*self._tokens, *self._entities):  # first: no new request reaches a closing service
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass
        try:
            self.streamer.close()  # the streamer stops any motion first, then exits
        finally:
            self._close_engines()

    def _close_engines(self) -> None:
        try:
            if self.dask is not None:
                self.dask.close()
        finally:
            self.pool.close()


def serve(opts: ServerOptions, ready: Callable[[Server], None] | None = None, stop_event: threading.Event | None = None) -> int:
    """Run until SIGINT/SIGTERM (or ``stop_event``); stops any motion before exiting."""
    configure_logging()
    boost_priority()  # the planning workers inherit it; the streamer process raises its own further
    stop_event = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop_event.set())
    server = Server(opts)
    log.info(dumps({"event": "serving", "arm": opts.arm, "instance_id": server.instance_id,
                    "listen": opts.listen or "config/default", "workers": opts.workers, "queue_max": opts.queue_max,
                    "planner": opts.planner_factory, "streamer_pid": server.streamer.pid,
                    **({"dask": server.dask.stats()} if server.dask else {})}))
    if ready:
        ready(server)
    try:
        while not stop_event.wait(0.5):
            pass
    finally:
        server.close()
        log.info(dumps({"event": "shutdown"}))
    return 0


__all__ = ["Server", "ServerOptions", "serve"]
