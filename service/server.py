"""``adl-motion serve``: the zenoh service (docs/PROTOCOL.md).

Two processes (and the planning workers): this one holds the plan store and answers plan, plans,
feasibility, execute and service/status; the streamer (``service/streamer.py``) owns the configured
zenoh session, the 250 Hz stream and ``stop``. Every query handler validates, answers or hands work to the worker pool, and returns; nothing a
request contains can raise out of a handler (the service never dies of a request). One JSON log
line per request on stderr: ``{"request_id", "key", "outcome", "ms", ...}``.
"""

from __future__ import annotations

import logging
import re
import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import zenoh

from core.arm import HOME
from core.errors import AdlMotionError, InvalidInput
from core.requests import FeasibilityRequest, planner_document

from . import protocol as P
from .config import DEFAULT_ARM, INSTANCE_ID_RE, Keys, boost_priority, new_instance_id, restored_scheduling
from .executor import ExecutorConfig, StartRefused, verified_connection
from .plan_store import PlanStore, StoredPlan
from .queries import answer, configure_logging, dumps, guarded, payload, reply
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
    scenes_dir: str | None = None  # scene files a request may name (inside it only); None: no paths at all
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
        self._connections = ThreadPoolExecutor(1, thread_name_prefix="connection")
        self._verifier = None  # planner.api.Planner, for the verification of connections (built on first use)
        self._verifier_state = "warming"  # "ready" / "failed" once the start-up warm-up ran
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
        # The verifier of connections is built, and run once, on the connection thread before any execute
        # reaches it (whatever the planner factory: every execute connects through it), so the first execute
        # does not build it inside its own answer time (about a second idle, far more on a loaded machine).
        # ``status()["connection_verifier"]`` says when it is ready.
        self._connections.submit(self._warm_verifier)

    def _warm_verifier(self) -> None:
        try:
            verified_connection(np.asarray(HOME), np.zeros(6), np.asarray(HOME), self._pipeline({}), 0.0,
                                self.opts.executor)
            self._verifier_state = "ready"
        except Exception:  # noqa: BLE001 - only a warm-up: the first execute builds it again
            self._verifier_state = "failed"
            log.exception("warming the connection verifier failed")

    # -- plumbing ----------------------------------------------------------------------------
    def _count(self) -> None:
        self.requests += 1

    # -- handlers ----------------------------------------------------------------------------
    def _plan_start(self, req: P.ServicePlanRequest) -> tuple[list[float] | None, str, dict | None]:
        """(start, start_source, refusal): the request's start, else the arm's (fresh and at rest), else HOME."""
        if req.start is not None:
            return list(req.start), "request", None
        out = self.streamer.arm_start(req.arm_id, for_execute=False)
        if out.get("ok"):
            return out["q"], "arm", None
        code = out["error"]["code"]
        if (code == "arm_absent" and req.arm_id is None) or (code == "arm_state_stale" and req.allow_home_start):
            return None, "home", None
        if code == "arm_state_stale":
            out["error"]["message"] += ("; or plan from HOME when the arm's state is stale with "
                                        "\"allow_home_start\": true, or give \"start\"")
        return None, "", out

    def _plan(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.ServicePlanRequest, payload(query))
        start, source, refusal = self._plan_start(req)
        if refusal is not None:
            reply(query, rid, self.keys.plan, refusal, t0)
            return
        doc = P.check_scene_refs(req.planner_request(start), self.opts.scenes_dir)
        req_key = P.request_key(doc)
        hit = self.store.lookup_request(req_key)
        if hit is not None:  # a repeated request: the same plan (planning is seeded, deterministic)
            reply(query, rid, self.keys.plan, {**hit.summary, "cached": True, "start_source": source}, t0,
                  plan_id=hit.plan_id)
            return

        def done(out: dict) -> None:
            summary = out["summary"]
            if summary.get("ok") and "trajectory_json" in out:
                plan = StoredPlan(plan_id=summary["plan_id"], summary=summary, trajectory_json=out["trajectory_json"],
                                  t=out["t"], q=out["q"], qd=out["qd"], qdd=out["qdd"], dt=out.get("dt", 0.004),
                                  meta=out.get("meta", {}))
                self.store.put(plan, req_key)
            reply(query, rid, self.keys.plan, {**summary, "start_source": source} if summary.get("ok") else summary,
                  t0, plan_id=summary.get("plan_id"), queue_ms=round(out.get("queue_ms", 0.0), 2))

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
        req = P.parse(FeasibilityRequest, payload(query))
        done = lambda out: reply(query, rid, self.keys.feasibility, out["summary"], t0)  # noqa: E731
        (self.dask or self.pool).submit("feasibility", P.check_scene_refs(planner_document(req), self.opts.scenes_dir), done)

    def _execute(self, query: zenoh.Query, rid: str) -> None:
        t0 = time.perf_counter()
        req = P.parse(P.ExecuteRequest, payload(query))
        plan = self.store.get(req.plan_id)
        if plan is None:
            raise InvalidInput(f"no plan {req.plan_id!r} in the store; plan it first (adl/{self.opts.arm}/plan)",
                               code="unknown_plan")
        # The connection is made and verified here, on a thread of its own (never in the streamer's 250 Hz loop).
        self._connections.submit(answer, query, rid, self.keys.execute, lambda q, r: self._start(q, r, req, plan, t0))

    def _start(self, query: zenoh.Query, rid: str, req: P.ExecuteRequest, plan: StoredPlan, t0: float) -> None:
        out = self._started(req, plan)
        reply(query, rid, self.keys.execute, out, t0, plan_id=req.plan_id, execution_id=out.get("execution_id"))

    def _started(self, req: P.ExecuteRequest, plan: StoredPlan) -> dict[str, Any]:
        """The arm checked (the streamer's ``check_arm``), the connection verified, the execution started."""
        arm = self.streamer.arm_start(req.arm_id)
        if not arm.get("ok"):
            return arm
        connection = None
        if req.connect:
            try:
                stream = self._connection(arm, plan)
            except StartRefused as e:
                return e.to_dict()
            connection = (stream.q, stream.qd, stream.qdd)
        return self.streamer.execute(plan, connection=connection, arm_id=arm["arm_id"], client_id=req.client_id,
                                     on_client_loss=req.on_client_loss)

    def _connection(self, arm: dict, plan: StoredPlan):
        """The verified connection from the arm's state to the plan's start (``StartRefused`` beyond reach)."""
        q = np.asarray(arm["q"])
        dev = float(np.max(np.abs(q - plan.q[0])))
        limit = self.opts.executor.connect_max_rad
        if dev > limit:
            raise StartRefused("start_mismatch", f"the arm is {dev:.4f} rad from the plan's start (a connection is "
                               f"made up to {limit} rad); re-plan without \"start\" (it then begins at the arm's "
                               "joints) or with \"start\": detail.arm_q", arm_id=arm["arm_id"],
                               arm_q=q.round(6).tolist(), plan_start=plan.q[0].round(6).tolist(),
                               max_deviation_rad=round(dev, 6), connect_max_rad=limit)
        stream, _ = verified_connection(q, np.asarray(arm["qd"]), plan.q[0], self._pipeline(plan.meta),
                                        float(plan.meta.get("payload_kg") or 0.0), self.opts.executor,
                                        attached=plan.meta.get("attached_at_start"))
        return stream

    def _pipeline(self, meta: dict):
        """The verifier's context for a plan's scene (built once per scene, or per inline scene document: the
        one the plan was made in); None for a plan naming no scene."""
        scene = meta.get("scene_document") or meta.get("scene") or "default"
        if scene == "none":
            return None
        if self._verifier is None:  # imported on first use: the server process starts without the planner stack
            from planner.api import Planner

            self._verifier = Planner()
        return self._verifier.pipeline(scene)

    def status(self) -> dict[str, Any]:
        return {"ok": True, "service": "adl-motion", "version": VERSION, "arm": self.opts.arm, "instance_id": self.instance_id,
                "uptime_s": round(time.time() - self.started, 3), "requests": self.requests,
                "plans_stored": len(self.store), "workers": self.pool.stats(), "connection_verifier": self._verifier_state,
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
        self._connections.shutdown(wait=True, cancel_futures=True)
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


@restored_scheduling()  # run in-process, the service leaves its caller's thread as it found it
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
