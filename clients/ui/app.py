"""``adl-motion ui``: the assistive web page's ASGI app (starlette), a zenoh client of the service.

The page never talks to zenoh. It talks to this app:

- ``GET /ws`` (websocket): the app pushes the whole screen state on every change; the page sends a
  heartbeat every 0.5 s and may send ``{"type": "stop"}``.
- ``POST /api/stop``: STOP. Served by its own thread pool straight to the service's ``stop``
  queryable; it never waits behind a plan request (plans run in another pool, and the service
  answers ``stop`` outside its planning workers).
- ``POST /api/select`` ``{"adl": id | "rest"}``, ``POST /api/execute`` ``{"plan_id"}``,
  ``POST /api/back``, ``GET /api/preview/<plan_id>``, ``GET /api/state``.

Safety: while the arm moves, the app watches the page. If no page is connected, or no heartbeat
arrived for ``heartbeat_s`` (the user lost their STOP button), it sends ``stop`` to the service. If
the arm disappears it sends ``stop`` too (the service also aborts on its own heartbeat). If the
service disappears, the page says so; the arm's own watchdog stops it when setpoints stop coming.

State is kept here, not in the page, so every open page shows the same thing and a reload resumes.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable

import numpy as np

from clients.client import TERMINAL_EVENTS, Client, ServiceError, ServiceTimeout, ServiceUnavailable, terminal_event
from core.arm import HOME
from core.errors import error_dict
from service.config import DEFAULT_ENDPOINT

from . import preview as PV
from .words import detail_rows, outcome_text, plain_title, plan_note, reason_text

log = logging.getLogger("adl_motion.ui")
STATIC = Path(__file__).with_name("static")
AT_REST_RAD = 0.01
ARM_STALE_MS = 500.0


def _catalog() -> list[dict]:
    from planner.adl_catalog import catalog_document

    return catalog_document()["adls"]


class Backend:
    """The UI's state machine and its link to the service (thread-safe; zenoh calls run in threads)."""

    def __init__(self, connect: str | None = None, arm: str = "xarm6", heartbeat_s: float = 2.0, seed: int = 1,
                 poll_s: float = 0.25, client_factory: Callable[..., Any] | None = None, catalog: list[dict] | None = None):
        self.connect, self.arm, self.heartbeat_s, self.seed, self.poll_s = connect, arm, heartbeat_s, seed, poll_s
        self._factory = client_factory or (lambda: Client(connect=connect, arm=arm, timeout_s=120))
        self.lock = threading.RLock()
        self._client = None
        self._client_lock = threading.Lock()
        self._next_connect = 0.0
        self._closed = threading.Event()
        self._stop_pool = ThreadPoolExecutor(2, thread_name_prefix="ui-stop")  # STOP only, never shared
        self._work_pool = ThreadPoolExecutor(2, thread_name_prefix="ui-work")
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._feas_thread: threading.Thread | None = None
        self._previews: dict[str, dict] = {}
        # state
        self.adls = [{"id": a["id"], "title": plain_title(a["id"], a["title"]), "paper_title": a["title"], "table1_no": a["table1_no"],
                      "paper_verdict": a.get("paper_verdict"), "status": "checking"} for a in (catalog or _catalog())]
        self.phase = "choose"  # choose | planning | preview | plan_failed | executing | stopping | finished
        self.task: dict | None = None
        self.plan: dict | None = None
        self.message: dict | None = None
        self.execution: dict | None = None
        self.result: dict | None = None
        self.service_ok = False
        self.service_text = "Connecting to the arm service…"
        self.arm_ok = False
        self.arm_q: list[float] | None = None
        self.arm_state = "unknown"
        self.last_scene = "default"
        self.live: dict | None = None
        self.pages = 0
        self.last_hb = 0.0
        self._gen = 0
        self._status_fails = 0
        self._svc_lost_at: float | None = None
        self._monitor = threading.Thread(target=self._monitor_loop, name="ui-monitor", daemon=True)

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self._monitor.start()

    def close(self) -> None:
        self._closed.set()
        with contextlib.suppress(Exception):
            if self.phase in ("executing", "stopping") and self._client is not None:
                self._client.stop("ui shutting down", timeout=1.0)
        self._monitor.join(2.0)
        self._work_pool.shutdown(wait=False, cancel_futures=True)
        self._stop_pool.shutdown(wait=False, cancel_futures=True)
        with self._client_lock:
            if self._client is not None:
                with contextlib.suppress(Exception):
                    self._client.close()
                self._client = None

    # -- change notification -----------------------------------------------------------------
    def listen(self, loop: asyncio.AbstractEventLoop, ev: asyncio.Event):
        item = (loop, ev)
        with self.lock:
            self._listeners.add(item)
        return item

    def unlisten(self, item) -> None:
        with self.lock:
            self._listeners.discard(item)

    def changed(self) -> None:
        with self.lock:
            listeners = list(self._listeners)
        for loop, ev in listeners:
            with contextlib.suppress(RuntimeError):  # loop closed
                loop.call_soon_threadsafe(ev.set)

    # -- the service link --------------------------------------------------------------------
    def client(self, force: bool = False):
        with self._client_lock:
            if self._client is None and (force or time.monotonic() >= self._next_connect) and not self._closed.is_set():
                try:
                    c = self._factory()
                except ServiceError as e:
                    self._next_connect = time.monotonic() + 1.0
                    self.service_text = "No connection to the arm service."
                    log.info("service not reachable: %s", e.message)
                    return None
                c.subscribe_status(self._on_status)
                self._client = c
            return self._client

    def _drop_client(self) -> None:
        with self._client_lock:
            c, self._client = self._client, None
            self._next_connect = time.monotonic() + 0.5
        if c is not None:
            def close():
                with contextlib.suppress(Exception):
                    c.close()
            threading.Thread(target=close, daemon=True).start()

    def _on_status(self, ev: dict) -> None:
        eid = ev.get("execution_id")
        with self.lock:
            ex = self.execution
            if ex is None or eid != ex["execution_id"]:
                return
            if ev.get("event") in TERMINAL_EVENTS:
                self._finish_locked(ev)
            elif ev.get("event") == "progress":
                ex["fraction"] = float(ev.get("fraction", ex["fraction"]))
                ex["t"] = float(ev.get("t", 0.0))
            elif ev.get("event") == "started":
                ex["duration_s"] = float(ev.get("duration_s", ex["duration_s"]))
        self.changed()

    def _finish_locked(self, ev: dict) -> None:
        if self.phase not in ("executing", "stopping"):
            return
        heading, text = outcome_text(ev)
        self.phase = "finished"
        self.result = {"event": ev.get("event"), "heading": heading, "text": text, "reason": ev.get("reason")}
        if self.execution is not None:
            self.execution["fraction"] = 1.0 if ev.get("event") == "done" else self.execution["fraction"]

    # -- monitor: connection, arm, heartbeat watchdog ------------------------------------------
    def _monitor_loop(self) -> None:
        while not self._closed.wait(self.poll_s):
            try:
                self._tick()
            except Exception:  # noqa: BLE001 - the watchdog must keep running
                log.exception("ui monitor tick failed")

    def _tick(self) -> None:
        now = time.monotonic()
        before = self._signature()
        c = self.client()
        st = None
        if c is not None:
            try:
                st = c.status(timeout=1.0)
                self._status_fails = 0
            except ServiceError:
                self._status_fails += 1
                if self._status_fails >= 10:  # reopen the session: the service may have restarted
                    self._drop_client()
                    self._status_fails = 0
        with self.lock:
            was_ok = self.service_ok
            if st is not None:
                self.service_ok, self.service_text = True, "Connected to the arm service."
                self._svc_lost_at = None
                a = st.get("arm") or {}
                age = a.get("state_age_ms")
                self.arm_ok = bool(a.get("alive")) and age is not None and age < ARM_STALE_MS
                self.arm_q = a.get("q") if self.arm_ok else None
                self.arm_state = st.get("state", "unknown")
            elif c is None or self._status_fails >= 2:
                self.service_ok = False
                self.service_text = "No connection to the arm service."
                self.arm_ok = False
                self._svc_lost_at = self._svc_lost_at or now
            moving = self.phase in ("executing", "stopping")
            ex = self.execution
        if st is not None and not was_ok:
            self._start_feasibility()
        if moving and ex is not None:
            self._watch_execution(c, st, ex, now)
        self._update_live()
        if self._signature() != before:
            self.changed()

    def _watch_execution(self, c, st, ex: dict, now: float) -> None:
        # 1. the page: no page, or no heartbeat -> stop (the user has lost their STOP button)
        with self.lock:
            pages, hb_age = self.pages, now - self.last_hb
        if self.phase == "executing" and (pages == 0 or hb_age > self.heartbeat_s):
            why = "no screen connected" if pages == 0 else f"screen heartbeat lost ({hb_age:.1f} s)"
            self._safety_stop(f"ui safety stop: {why}")
        # 2. the arm lost while moving -> stop (the service aborts too; this is belt and braces)
        if st is not None and not self.arm_ok and self.phase == "executing":
            self._safety_stop("ui safety stop: arm connection lost")
        # 3. the terminal event, if its publication was missed
        if c is not None:
            term = terminal_event(c.events(ex["execution_id"]))
            if term is not None:
                with self.lock:
                    self._finish_locked(term)
            elif st is not None and st.get("state") == "idle" and now - ex["started"] > 3.0:
                with self.lock:
                    ex.setdefault("idle_since", now)
                    if now - ex["idle_since"] > 2.0:
                        self._finish_locked({"event": "ended"})
        # 4. the service lost while moving: say so, and end the screen after a while
        with self.lock:
            if not self.service_ok and self._svc_lost_at and now - self._svc_lost_at > 3.0 and self.phase in ("executing", "stopping"):
                self.phase = "finished"
                self.result = {"event": "connection_lost", "heading": "Connection lost",
                               "text": "The connection to the arm service was lost during the motion. The arm stops by "
                                       "itself when it receives no more commands. Check the arm before you continue."}

    def _safety_stop(self, reason: str) -> None:
        with self.lock:
            if self.phase != "executing":
                return
            self.phase = "stopping"
        log.warning("safety stop: %s", reason)
        self._stop_pool.submit(self._stop_call, reason)

    def _update_live(self) -> None:
        with self.lock:
            q, scene, show = self.arm_q, self.last_scene, self.phase in ("executing", "stopping", "finished")
            if self.phase in ("preview", "planning") and self.plan is not None:
                scene = self._previews.get(self.plan["plan_id"], {}).get("scene", scene)
        live = PV.live_point(scene, q) if (q is not None and show) else None
        with self.lock:
            self.live = live

    def _signature(self) -> str:
        with self.lock:
            return json.dumps([self.phase, self.service_ok, self.arm_ok, self.arm_state, self.live,
                               self.execution and self.execution.get("fraction"), self._at_rest()], default=str)

    def _at_rest(self) -> bool | None:
        q = self.arm_q
        if q is None:
            return None
        return bool(np.max(np.abs(np.asarray(q) - np.asarray(HOME))) <= AT_REST_RAD)

    # -- feasibility: plan every ADL once from rest, through the service ------------------------
    def _start_feasibility(self) -> None:
        with self.lock:
            if self._feas_thread is not None and self._feas_thread.is_alive():
                return
            if all(a["status"] in ("feasible", "infeasible") for a in self.adls):
                return
            self._feas_thread = threading.Thread(target=self._feasibility_loop, name="ui-feasibility", daemon=True)
            self._feas_thread.start()

    def _feasibility_loop(self) -> None:
        for a in list(self.adls):
            if a["status"] in ("feasible", "infeasible"):
                continue
            # the user first: no background planning while they plan or the arm moves
            while not self._closed.is_set() and self.phase in ("planning", "executing", "stopping"):
                time.sleep(0.1)
            c = self.client()
            if c is None or self._closed.is_set():
                return
            try:
                s = c.plan({"adl": a["id"], "seed": self.seed}, timeout=120)
                upd = {"status": "feasible", "duration_s": round(float(s.get("duration_s", 0.0)), 1), "note": plan_note(s)}
            except (ServiceUnavailable, ServiceTimeout):
                upd = {"status": "unknown", "reason_text": "Could not be checked: the arm service did not answer."}
            except ServiceError as e:
                upd = {"status": "infeasible", "reason_code": e.code, "reason_text": reason_text(e.code, e.detail),
                       "details": e.message}
            with self.lock:
                a.update(upd)
            self.changed()
            if upd["status"] == "unknown":
                return  # retried when the service is back

    # -- user actions ------------------------------------------------------------------------
    def select(self, adl_id: str) -> dict:
        with self.lock:
            if self.phase in ("executing", "stopping"):
                return error_dict("executing", reason_text("executing"))
            if adl_id == "rest":
                task = {"id": "rest", "title": "Move the arm back to rest", "kind": "rest"}
            else:
                a = next((x for x in self.adls if x["id"] == adl_id), None)
                if a is None:
                    return error_dict("unknown_adl", reason_text("unknown_adl"))
                if a["status"] == "infeasible":
                    return error_dict(a.get("reason_code", "infeasible"), a.get("reason_text", ""))
                task = {"id": a["id"], "title": a["title"], "kind": "adl"}
            self._gen += 1
            gen = self._gen
            self.phase, self.task, self.plan, self.message, self.result, self.execution = "planning", task, None, None, None, None
        self.changed()
        self._work_pool.submit(self._plan_job, gen, task)
        return {"ok": True, "phase": "planning"}

    def _plan_job(self, gen: int, task: dict) -> None:
        try:
            c = self.client(force=True)
            if c is None:
                raise ServiceUnavailable("no connection to the service")
            q = self.arm_q
            away = q is not None and not self._at_rest()
            if task["kind"] == "rest":
                if q is None:
                    raise ServiceError("arm_absent", "the arm does not report its joints")
                if not away:
                    raise ServiceError("already_at_rest", "the arm is at its rest position")
                req = {"joints": list(HOME), "scene": self.last_scene, "seed": self.seed}
            else:
                req = {"adl": task["id"], "seed": self.seed}
            # no "start": the service plans from the arm's own state (its reply's start_source says so)
            summary = c.plan(req, timeout=120)
            traj = c.fetch(summary["plan_id"], timeout=30)
            if task["kind"] == "rest":
                traj = {**traj, "scene": self.last_scene}
            pv = PV.build_preview(traj, summary, task["title"])
            with self.lock:
                if gen != self._gen:
                    return
                self._previews = {summary["plan_id"]: pv, **{k: v for k, v in list(self._previews.items())[-4:]}}
                self.plan = {"plan_id": summary["plan_id"], "duration_s": pv["duration_s"], "note": plan_note(summary)}
                self.phase = "preview"
        except ServiceError as e:
            text = "The arm is already at rest." if e.code == "already_at_rest" else reason_text(e.code, e.detail)
            with self.lock:
                if gen != self._gen:
                    return
                self.phase = "plan_failed"
                self.message = {"heading": "Not possible right now", "text": text, "details": e.message, "code": e.code,
                                "facts": detail_rows(e.code, e.detail)}
        except Exception as e:  # noqa: BLE001 - show it, do not hang on "planning"
            log.exception("planning failed")
            with self.lock:
                if gen == self._gen:
                    self.phase = "plan_failed"
                    self.message = {"heading": "Not possible right now", "text": "Something went wrong while planning.",
                                    "details": f"{type(e).__name__}: {e}", "code": "internal_error"}
        self.changed()

    def preview(self, plan_id: str) -> dict | None:
        with self.lock:
            return self._previews.get(plan_id)

    def execute(self, plan_id: str) -> dict:
        with self.lock:
            if self.phase != "preview" or self.plan is None or self.plan["plan_id"] != plan_id:
                return error_dict("not_ready", "This motion is not ready to start. Choose the task again.")
            pv = self._previews.get(plan_id, {})
        c = self.client(force=True)
        try:
            if c is None:
                raise ServiceUnavailable("no connection to the service")
            ex = self._execute_when_idle(c, plan_id)
        except ServiceError as e:
            with self.lock:
                self.phase = "plan_failed"
                self.message = {"heading": "Could not start", "text": reason_text(e.code, e.detail), "details": e.message,
                                "code": e.code}
            self.changed()
            return error_dict(e.code, reason_text(e.code, e.detail))
        with self.lock:
            self.execution = {"execution_id": ex.execution_id, "plan_id": plan_id, "fraction": 0.0, "t": 0.0,
                              "duration_s": float(ex.reply.get("duration_s", pv.get("duration_s", 0.0))),
                              "started": time.monotonic()}
            self.last_hb = max(self.last_hb, time.monotonic())
            self.phase, self.result = "executing", None
            self.last_scene = pv.get("scene", self.last_scene)
            term = terminal_event(c.events(ex.execution_id))
            if term:
                self._finish_locked(term)
        self.changed()
        return {"ok": True, "execution_id": ex.execution_id}

    @staticmethod
    def _execute_when_idle(c, plan_id: str, wait_s: float = 3.0):
        """Execute; if the service is still braking after an earlier stop or abort, wait a moment for it."""
        end = time.monotonic() + wait_s
        while True:
            try:
                return c.execute(plan_id, connect=True, timeout=5)
            except ServiceError as e:
                if e.code not in ("executing", "arm_moving") or time.monotonic() > end:
                    raise
                time.sleep(0.1)

    def back(self) -> dict:
        with self.lock:
            if self.phase in ("executing", "stopping"):
                return error_dict("executing", reason_text("executing"))
            self._gen += 1
            self.phase, self.task, self.plan, self.message, self.result, self.execution = "choose", None, None, None, None, None
        self.changed()
        return {"ok": True}

    def stop(self, reason: str = "STOP pressed by the user") -> dict:
        """Called from the STOP pool only."""
        with self.lock:
            if self.phase == "executing":
                self.phase = "stopping"
        self.changed()
        return self._stop_call(reason)

    def _stop_call(self, reason: str) -> dict:
        c = self.client(force=True)
        if c is None:
            return error_dict("service_unavailable", "No connection to the arm service: the arm cannot be stopped from this "
                        "screen. It stops by itself when it receives no more commands.")
        try:
            reply = c.stop(reason, timeout=2.0)
        except ServiceError as e:
            return error_dict(e.code, "The arm service did not confirm the stop. " + reason_text(e.code, e.detail))
        self.changed()
        return reply

    def submit_stop(self, reason: str = "STOP pressed by the user"):
        return self._stop_pool.submit(self.stop, reason)

    # -- pages -------------------------------------------------------------------------------
    def heartbeat(self) -> None:
        with self.lock:
            self.last_hb = time.monotonic()

    def page_opened(self) -> None:
        with self.lock:
            self.pages += 1
            self.last_hb = time.monotonic()

    def page_closed(self) -> None:
        with self.lock:
            self.pages = max(0, self.pages - 1)
            lost = self.pages == 0 and self.phase == "executing"
        if lost:
            self._safety_stop("ui safety stop: screen closed")
            self.changed()

    def snapshot(self) -> dict:
        order = {"feasible": 0, "checking": 1, "unknown": 2, "infeasible": 3}
        with self.lock:
            adls = sorted((dict(a) for a in self.adls), key=lambda a: (order.get(a["status"], 9), a["table1_no"]))
            ex = None
            if self.execution is not None:
                e = self.execution
                ex = {"execution_id": e["execution_id"], "plan_id": e["plan_id"], "fraction": e["fraction"],
                      "duration_s": e["duration_s"],
                      "remaining_s": round(max(0.0, e["duration_s"] * (1 - e["fraction"])), 1)}
            return {
                "phase": self.phase,
                "service": {"connected": self.service_ok, "text": self.service_text},
                "arm": {"connected": self.arm_ok, "at_rest": self._at_rest(), "state": self.arm_state,
                        "text": "The arm is connected." if self.arm_ok else
                        ("The arm is not connected." if self.service_ok else "Arm status unknown.")},
                "adls": adls,
                "checking": sum(a["status"] == "checking" for a in adls),
                "task": self.task,
                "plan": self.plan,
                "message": self.message,
                "execution": ex,
                "result": self.result,
                "live": self.live,
                "heartbeat_s": self.heartbeat_s,
            }


# -- ASGI --------------------------------------------------------------------------------------

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
TOKEN_COOKIE = "adl_ui_token"
TOKEN_HEADER = "x-adl-ui-token"


class _HostGuard:
    """Starlette's TrustedHostMiddleware, answering 403 (not 400) to a foreign Host: a page of another
    site that reaches this app through DNS rebinding (evil.example resolving to 127.0.0.1) is refused
    before any route runs."""

    def __init__(self, app, allowed_hosts):
        from starlette.middleware.trustedhost import TrustedHostMiddleware

        async def passed(scope, receive, send):
            scope["adl_host_ok"] = True
            await app(scope, receive, send)

        self.inner = TrustedHostMiddleware(passed, allowed_hosts=list(allowed_hosts), www_redirect=False)

    async def __call__(self, scope, receive, send):
        async def send_403(msg):
            if msg.get("type") in ("http.response.start", "websocket.http.response.start") and not scope.get("adl_host_ok"):
                msg = {**msg, "status": 403}
            await send(msg)

        await self.inner(scope, receive, send_403)


def allowed_hosts(host: str | None = None, extra=()) -> list[str]:
    """The Host names the page may be reached by: loopback, the address it is served on, and any given."""
    hosts = list(LOOPBACK_HOSTS)
    for h in (host, *extra):
        h = f"[{h}]" if h and ":" in h and not h.startswith("[") else h  # the Host header brackets IPv6
        if h and h not in ("0.0.0.0", "[::]") and h not in hosts:
            hosts.append(h)
    return hosts


def create_app(backend: Backend, allowed_origins: set[str] | None = None, token: str | None = None,
               hosts: list[str] | None = None):
    """The page's ASGI app. ``token``: the per-launch secret; state-changing calls and the websocket
    need it (cookie set when the page is opened with ``?token=``, or the X-ADL-UI-Token header).
    STOP needs no token: it is one press for the page, and stopping is refused to no page of this
    host. ``hosts``: the Host names accepted (default: loopback only)."""
    import hmac

    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocket, WebSocketDisconnect

    def origin_ok(headers) -> bool:
        """Refuse other web sites driving the arm from the user's browser (CSRF): same host only."""
        origin = headers.get("origin")
        if origin is None:
            return True
        host = headers.get("host", "")
        return origin in (f"http://{host}", f"https://{host}") or (allowed_origins is not None and origin in allowed_origins)

    def cookie_name(conn) -> str:  # cookies ignore the port: one name per port, so two UIs on one host coexist
        return f"{TOKEN_COOKIE}_{conn.url.port or 80}"

    def token_ok(conn) -> bool:
        if token is None:
            return True
        # any one that matches: a stale cookie of an earlier launch must not hide the URL's new token
        given = (conn.headers.get(TOKEN_HEADER), conn.query_params.get("token"), conn.cookies.get(cookie_name(conn)))
        return any(g is not None and hmac.compare_digest(g.encode(), token.encode()) for g in given)

    def refused(what: str):
        return JSONResponse(error_dict("forbidden", f"{what}: open the page with the URL that `adl-motion ui` printed "
                                 "(it carries this launch's token)"), status_code=403)

    async def body(request: Request) -> dict:
        try:
            doc = await request.json()
        except ValueError:
            doc = {}
        return doc if isinstance(doc, dict) else {}

    def guarded(fn, need_token: bool = True):
        async def handler(request: Request):
            if not origin_ok(request.headers):
                return JSONResponse(error_dict("forbidden_origin", "requests from other sites are refused"), status_code=403)
            if need_token and not token_ok(request):
                return refused("this request has no valid token")
            return await fn(request)
        return handler

    async def index(request: Request):
        if not token_ok(request):
            return PlainTextResponse("This page needs the link that `adl-motion ui` printed when it started "
                                     "(http://127.0.0.1:PORT/?token=...).", status_code=403)
        resp = FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})
        if token is not None:  # the page's later calls and its websocket carry the token as a same-site cookie
            resp.set_cookie(cookie_name(request), token, httponly=True, samesite="strict")
        return resp

    async def state(request: Request):
        if request.query_params.get("heartbeat") and token_ok(request):
            backend.heartbeat()
        return JSONResponse(backend.snapshot())

    async def stop(request: Request):
        # STOP before anything else, even before reading the body; its own thread pool.
        reply = await asyncio.wrap_future(backend.submit_stop())
        return JSONResponse(reply, status_code=200 if reply.get("ok", True) else 503)

    async def select(request: Request):
        doc = await body(request)
        reply = backend.select(str(doc.get("adl", "")))
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def execute(request: Request):
        doc = await body(request)
        reply = await asyncio.to_thread(backend.execute, str(doc.get("plan_id", "")))
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def back(request: Request):
        reply = backend.back()
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def get_preview(request: Request):
        pv = backend.preview(request.path_params["plan_id"])
        if pv is None:
            return JSONResponse(error_dict("unknown_plan", "no preview for this plan"), status_code=404)
        return JSONResponse(pv)

    async def ws(websocket: WebSocket):
        if not origin_ok(websocket.headers) or not token_ok(websocket):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        loop = asyncio.get_running_loop()
        ev = asyncio.Event()
        item = backend.listen(loop, ev)
        backend.page_opened()

        async def sender():
            last = None
            while True:
                doc = json.dumps({"type": "state", "state": backend.snapshot()})
                if doc != last:
                    await websocket.send_text(doc)
                    last = doc
                ev.clear()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(ev.wait(), 1.0)

        task = asyncio.create_task(sender())
        try:
            while True:
                msg = await websocket.receive_text()
                try:
                    doc = json.loads(msg)
                except ValueError:
                    continue
                kind = doc.get("type") if isinstance(doc, dict) else None
                if kind == "stop":
                    backend.submit_stop()
                backend.heartbeat()
        except WebSocketDisconnect:
            pass
        finally:
            task.cancel()
            backend.unlisten(item)
            backend.page_closed()

    async def favicon(request: Request):
        return Response(status_code=204)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        backend.start()
        try:
            yield
        finally:
            await asyncio.to_thread(backend.close)

    routes = [
        Route("/", index),
        Route("/favicon.ico", favicon),
        Route("/api/state", state),
        Route("/api/preview/{plan_id}", get_preview),
        Route("/api/stop", guarded(stop, need_token=False), methods=["POST"]),
        Route("/api/select", guarded(select), methods=["POST"]),
        Route("/api/execute", guarded(execute), methods=["POST"]),
        Route("/api/back", guarded(back), methods=["POST"]),
        WebSocketRoute("/ws", ws),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan)
    return _HostGuard(app, hosts or allowed_hosts())


def run_ui(port: int = 8765, host: str = "127.0.0.1", connect: str | None = None, arm: str = "xarm6",
           heartbeat_s: float = 2.0, seed: int = 1, with_sim: bool = False, allow_hosts=(), log_dir: str | None = None) -> dict | None:
    """Serve the page. ``with_sim``: also start the service and the simulated arm as children on
    ``connect`` (default tcp/127.0.0.1:7447), which must be free: the UI never attaches to a service
    it did not start unless it is run without ``--with-sim``."""
    import secrets
    import tempfile

    import uvicorn

    from clients.launcher import Children, require_free, tcp_host_port

    require_free(host if host not in ("0.0.0.0", "::") else "127.0.0.1", port, "the page's HTTP port", "--port")
    ep = connect or DEFAULT_ENDPOINT
    if with_sim and (hp := tcp_host_port(ep)) is not None:
        require_free(*hp, "the service endpoint", "--connect ENDPOINT (or drop --with-sim to use the running service)")
    token = secrets.token_urlsafe(24)
    logs = Path(log_dir or tempfile.mkdtemp(prefix="adl-ui-"))
    with Children() as kids:
        if with_sim:
            kids.start("the service (adl-motion serve)", ["serve", "--listen", ep], logs / "serve.log")
            kids.start("the simulated arm (adl-motion sim-arm)", ["sim-arm", "--connect", ep, "--q0", *map(str, HOME)],
                       logs / "sim-arm.log")
        backend = Backend(connect=connect, arm=arm, heartbeat_s=heartbeat_s, seed=seed)
        app = create_app(backend, token=token, hosts=allowed_hosts(host, allow_hosts))
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") else (f"[{host}]" if ":" in host else host)
        print(f"adl-motion ui: open http://{shown}:{port}/?token={token}", flush=True)
        print(f"  service {ep}" + (f" (started here; logs in {logs})" if with_sim else "") + "; Ctrl+C to quit", flush=True)
        server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", ws="websockets-sansio",
                                               lifespan="on"))
        server.run()
    return None
