"""The page's backend: the I/O around the state machine of ``clients/ui/state.py``.

It holds the zenoh client of the service (opened lazily, re-opened after a run of failed polls, not
retried for a moment after a refusal), a monitor thread that polls the service every ``poll_s``
(the watchdog's clock), a STOP thread pool of its own (STOP never waits behind a plan) and a work
pool for plans. Everything that happens becomes an event for ``transition``; what a transition
asks for (``PlanTask``, ``SafetyStop``, ``CheckFeasibility``, ``ClearFault``) is done here. Pages are told
of every change of what they show. The arm controllers' state stream (``adl/<arm>/state/<arm_id>``) is
watched for their latched fault: each change of it is an ``ArmReported`` event.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

from clients.client import Client, ServiceError, ServiceTimeout, ServiceUnavailable, terminal_event
from core.arm import HOME
from core.errors import error_dict
from planner.adl_catalog import catalog_document

from . import preview as PV
from . import state as S
from .words import detail_rows, plain_title, plan_note, reason_text

log = logging.getLogger("adl_motion.ui")
STATUS_FAILS_TO_REOPEN = 10  # polls failed in a row: reopen the session (the service may have restarted)
MAX_PREVIEWS = 5
CLEAR_TIMEOUT_S = 3.0  # the arm answers a clear-fault request between two 4 ms cycles


class Backend:
    """The UI's link to the service, driving its state machine (thread-safe; zenoh calls run in threads)."""

    def __init__(self, connect: str | None = None, arm: str = "xarm6", heartbeat_s: float = 2.0, seed: int = 1,
                 poll_s: float = 0.25, client_factory: Callable[..., Any] | None = None, catalog: list[dict] | None = None):
        self.connect, self.arm, self.heartbeat_s, self.seed, self.poll_s = connect, arm, heartbeat_s, seed, poll_s
        self._factory = client_factory or (lambda: Client(connect=connect, arm=arm, timeout_s=120))
        self.lock = threading.RLock()
        self.state = S.initial(catalog or catalog_document()["adls"], plain_title, heartbeat_s)
        self.live: dict | None = None  # the arm's current TCP on the preview (drawn from the state)
        self._client = None
        self._client_lock = threading.Lock()
        self._next_connect = 0.0
        self._status_fails = 0
        self._closed = threading.Event()
        self._stop_pool = ThreadPoolExecutor(2, thread_name_prefix="ui-stop")  # STOP only, never shared
        self._work_pool = ThreadPoolExecutor(2, thread_name_prefix="ui-work")
        self._listeners: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._feas_thread: threading.Thread | None = None
        self._previews: dict[str, dict] = {}
        self._arm_faults: dict[str, str | None] = {}  # arm id -> its fault as last reported (JSON), None: no fault
        self._clear_future = None
        self._monitor = threading.Thread(target=self._monitor_loop, name="ui-monitor", daemon=True)

    # -- the state machine ---------------------------------------------------------------------
    def dispatch(self, event) -> S.Transition:
        """Apply ``event``; carry out the effects it asks for; tell the pages if what they show changed."""
        with self.lock:
            before = self.state
            tr = S.transition(before, event)
            self.state = tr.state
            shown = S.view(before, self.live) != S.view(tr.state, self.live)
        for eff in tr.effects:
            if isinstance(eff, S.PlanTask):
                self._work_pool.submit(self._plan_job, eff.gen, eff.task)
            elif isinstance(eff, S.SafetyStop):
                log.warning("safety stop: %s", eff.reason)
                self._stop_pool.submit(self._stop_call, eff.reason)
            elif isinstance(eff, S.CheckFeasibility):
                self._start_feasibility()
            elif isinstance(eff, S.ClearFault):
                self._clear_future = self._work_pool.submit(self._clear_fault_job, eff.arm_id)
        if shown:
            self.changed()
        return tr

    @property
    def phase(self) -> S.Phase:
        return self.state.phase

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self._monitor.start()

    def close(self) -> None:
        self._closed.set()
        with contextlib.suppress(Exception):
            if self.phase in S.MOVING and self._client is not None:
                self._client.stop("ui shutting down", timeout=1.0)
        if self._monitor.is_alive():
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
                    log.info("service not reachable: %s", e.message)
                    c = None
                if c is None:
                    unreachable = True
                else:
                    c.subscribe_status(lambda ev: self.dispatch(S.ServiceEvent(ev)))
                    c.session.declare_subscriber(c.keys.state, self._on_arm_state)  # closed with the session
                    self._client, unreachable = c, False
            else:
                unreachable = False
            c = self._client
        if unreachable:
            self.dispatch(S.ServiceUnreachable())
        return c

    def _drop_client(self) -> None:
        with self._client_lock:
            c, self._client = self._client, None
            self._next_connect = time.monotonic() + 0.5
        if c is not None:
            def close():
                with contextlib.suppress(Exception):
                    c.close()
            threading.Thread(target=close, daemon=True).start()

    def _on_arm_state(self, sample) -> None:
        """An arm state (250 Hz, a zenoh thread): an event only when the arm's fault changes."""
        try:
            doc = json.loads(sample.payload.to_bytes())
            arm_id, in_fault = str(doc["arm_id"]), doc.get("mode") == "fault"
        except (ValueError, KeyError, TypeError):
            return  # the service validates and counts invalid states; the page only looks for faults
        fault = doc.get("fault") if isinstance(doc.get("fault"), dict) else {}
        seen = json.dumps(fault, sort_keys=True) if in_fault else None
        with self.lock:
            if arm_id in self._arm_faults and self._arm_faults[arm_id] == seen:
                return
            self._arm_faults[arm_id] = seen
        self.dispatch(S.ArmReported(arm_id, fault if in_fault else None))

    # -- monitor: the poll that drives the watchdog -------------------------------------------
    def _monitor_loop(self) -> None:
        while not self._closed.wait(self.poll_s):
            try:
                self._tick()
            except Exception:  # noqa: BLE001 - the watchdog must keep running
                log.exception("ui monitor tick failed")

    def _tick(self) -> None:
        c = self.client()
        st = None
        if c is not None:
            try:
                st = c.status(timeout=1.0)
                self._status_fails = 0
            except ServiceError:
                self._status_fails += 1
                if self._status_fails >= STATUS_FAILS_TO_REOPEN:
                    self._drop_client()
                    self._status_fails = 0
        ex = self.state.execution
        term = terminal_event(c.events(ex.execution_id)) if c is not None and ex is not None and self.phase in S.MOVING else None
        self.dispatch(S.Polled(time.monotonic(), st, c is not None, self._status_fails, term))
        self._update_live()

    def _update_live(self) -> None:
        """The arm's TCP on the page's drawing while it moves and after (in the scene of the last motion)."""
        s = self.state
        show = s.phase in (S.Phase.EXECUTING, S.Phase.STOPPING, S.Phase.FINISHED)
        live = PV.live_point(s.last_scene, list(s.arm_q)) if (s.arm_q is not None and show) else None
        with self.lock:
            changed, self.live = live != self.live, live
        if changed:
            self.changed()

    # -- feasibility: plan every ADL once from rest, through the service ------------------------
    def _start_feasibility(self) -> None:
        with self.lock:
            if self._feas_thread is not None and self._feas_thread.is_alive():
                return
            if not S.unchecked(self.state):
                return
            self._feas_thread = threading.Thread(target=self._feasibility_loop, name="ui-feasibility", daemon=True)
            self._feas_thread.start()

    def _feasibility_loop(self) -> None:
        for adl in S.unchecked(self.state):
            # the user first: no background planning while they plan or the arm moves
            while not self._closed.is_set() and self.phase in (S.Phase.PLANNING, *S.MOVING):
                time.sleep(0.1)
            c = self.client()
            if c is None or self._closed.is_set():
                return
            try:
                s = c.plan({"adl": adl, "seed": self.seed}, timeout=120)
                upd = {"status": "feasible", "duration_s": round(float(s.get("duration_s", 0.0)), 1), "note": plan_note(s)}
            except (ServiceUnavailable, ServiceTimeout):
                upd = {"status": "unknown", "reason_text": "Could not be checked: the arm service did not answer."}
            except ServiceError as e:
                upd = {"status": "infeasible", "reason_code": e.code, "reason_text": reason_text(e.code, e.detail),
                       "details": e.message}
            self.dispatch(S.Checked(adl, upd))
            if upd["status"] == "unknown":
                return  # retried when the service is back

    # -- user actions ------------------------------------------------------------------------
    def select(self, adl_id: str) -> dict:
        return self.dispatch(S.Select(adl_id)).reply

    def _plan_job(self, gen: int, task: dict) -> None:
        try:
            c = self.client(force=True)
            if c is None:
                raise ServiceUnavailable("no connection to the service")
            s = self.state
            away = s.arm_q is not None and not S.at_rest(s)
            if task["kind"] == "rest":
                if s.arm_q is None:
                    raise ServiceError("arm_absent", "the arm does not report its joints")
                if not away:
                    raise ServiceError("already_at_rest", "the arm is at its rest position")
                req = {"joints": list(HOME), "scene": s.last_scene, "seed": self.seed}
            else:
                req = {"adl": task["id"], "seed": self.seed}
            # no "start": the service plans from the arm's own state (its reply's start_source says so)
            summary = c.plan(req, timeout=120)
            traj = c.fetch(summary["plan_id"], timeout=30)
            if task["kind"] == "rest":
                traj = {**traj, "scene": s.last_scene}
            pv = PV.build_preview(traj, summary, task["title"])
            with self.lock:
                if gen == self.state.gen:
                    kept = list(self._previews.items())[-(MAX_PREVIEWS - 1):]
                    self._previews = {summary["plan_id"]: pv, **dict(kept)}
            event = S.PlanReady(gen, {"plan_id": summary["plan_id"], "duration_s": pv["duration_s"], "note": plan_note(summary)})
        except ServiceError as e:
            text = "The arm is already at rest." if e.code == "already_at_rest" else reason_text(e.code, e.detail)
            event = S.PlanFailed(gen, {"heading": "Not possible right now", "text": text, "details": e.message, "code": e.code,
                                       "facts": detail_rows(e.code, e.detail)})
        except Exception as e:  # noqa: BLE001 - show it, do not hang on "planning"
            log.exception("planning failed")
            event = S.PlanFailed(gen, {"heading": "Not possible right now", "text": "Something went wrong while planning.",
                                       "details": f"{type(e).__name__}: {e}", "code": "internal_error"})
        self.dispatch(event)

    def preview(self, plan_id: str) -> dict | None:
        with self.lock:
            return self._previews.get(plan_id)

    def execute(self, plan_id: str) -> dict:
        tr = self.dispatch(S.ExecuteRequested(plan_id))
        if tr.refusal is not None:
            return tr.refusal
        pv = self.preview(plan_id) or {}
        c = self.client(force=True)
        try:
            if c is None:
                raise ServiceUnavailable("no connection to the service")
            ex = self._execute_when_idle(c, plan_id)
        except ServiceError as e:
            self.dispatch(S.ExecuteFailed({"heading": "Could not start", "text": reason_text(e.code, e.detail),
                                           "details": e.message, "code": e.code}))
            return error_dict(e.code, reason_text(e.code, e.detail))
        self.dispatch(S.Started(ex.execution_id, plan_id, float(ex.reply.get("duration_s", pv.get("duration_s", 0.0))),
                                pv.get("scene", self.state.last_scene), time.monotonic()))
        term = terminal_event(c.events(ex.execution_id))
        if term:
            self.dispatch(S.ServiceEvent(term))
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

    def clear_fault(self) -> dict:
        """Clear the arm's fault (the page's confirmed request): the arm's reply, or the refusal in plain words."""
        tr = self.dispatch(S.ClearFaultRequested())
        if tr.refusal is not None:
            return tr.refusal
        return self._clear_future.result(timeout=CLEAR_TIMEOUT_S + 5.0)

    def _clear_fault_job(self, arm_id: str) -> dict:
        try:
            c = self.client(force=True)
            if c is None:
                raise ServiceUnavailable("no connection to the service")
            reply = c.clear_fault(arm_id, timeout=CLEAR_TIMEOUT_S)
        except ServiceError as e:
            log.info("clear fault of %s refused: [%s] %s", arm_id, e.code, e.message)
            self.dispatch(S.ClearFaultFailed(e.code, e.message, dict(e.detail or {})))
            return error_dict(e.code, reason_text(e.code, e.detail), **(e.detail or {}))
        log.warning("fault of %s cleared from the page: %s", arm_id, reply.get("cleared"))
        self.dispatch(S.ClearFaultDone(reply))
        return reply

    def back(self) -> dict:
        return self.dispatch(S.Back()).refusal or {"ok": True}

    def stop(self, reason: str = "STOP pressed by the user") -> dict:
        """Called from the STOP pool only."""
        self.dispatch(S.StopPressed())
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
        self.dispatch(S.Heartbeat(time.monotonic()))

    def page_opened(self) -> None:
        self.dispatch(S.PageOpened(time.monotonic()))

    def page_closed(self) -> None:
        self.dispatch(S.PageClosed())

    def snapshot(self) -> dict:
        with self.lock:
            return S.view(self.state, self.live)
