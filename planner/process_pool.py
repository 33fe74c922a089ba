"""One pool of planning worker *processes*, for the service and for batch feasibility (issue 18).

Why processes: planning is CPU-bound Python (OMPL, TOPP-RA, FCL callbacks); in threads it would
hold the GIL that the service's query handlers need. Each worker builds its ``Planner`` once at
start (``factory``) and then runs tasks through ``handler(planner, kind, doc) -> dict``.

Why not ``concurrent.futures.ProcessPoolExecutor``: one dead worker breaks that whole pool. Here a
dead or hung worker fails only its own task (a structured ``worker_crashed`` / ``worker_timeout``
reply) and is replaced; a planner that cannot even start is retried with a back-off and the waiting
tasks are answered ``planner_unavailable``.

Workers are never forked from the owning process (it may run zenoh, Dask or pool threads, which a
fork would copy in an undefined state): they are spawned, or (``preload=``) forked from
``multiprocessing``'s fork server, a clean single-threaded process that imported the ``preload``
modules once, so a worker starts without paying the planning stack's imports again. Either way a
worker dies with the process that owns the pool, even when that one is SIGKILLed.

This module is part of the planner layer (``service`` and ``planner.feasibility`` both use it) and
imports nothing above it.
"""

from __future__ import annotations

import ctypes
import importlib
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Callable

from core.errors import AdlMotionError, ErrorCode, error_dict

Callback = Callable[[dict[str, Any]], None]
Handler = Callable[[Any, str, Any], dict]
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class Busy(AdlMotionError):
    code = ErrorCode.BUSY


def error_reply(code: str, message: str, **facts) -> dict[str, Any]:
    """A task's reply when the pool, not the handler, answers it: ``{"summary": <wire error>}``."""
    return {"summary": error_dict(code, message, **facts)}


def resolve(ref):
    """``"module:attr"`` -> the object (a factory or handler named by a string), else ``ref``."""
    if not isinstance(ref, str):
        return ref
    mod, _, attr = ref.partition(":")
    return getattr(importlib.import_module(mod), attr or "Planner")


def prepared_planner(factory=None, adls=True):
    """A worker's Planner: ``factory()`` (a callable or ``"module:attr"``; default ``Planner``), then
    ``prepare``d for ``adls`` (True: every Table 1 ADL; None: not prepared) where it can be, so the
    worker's first plan of each ADL costs what the next ones do (``Planner.prepare``). Pass it as
    ``functools.partial(prepared_planner, factory, adls)``."""
    if factory is None:
        from .api import Planner as factory  # this layer's own Planner; imported in the worker only
    planner = resolve(factory)()
    if adls is not None and hasattr(planner, "prepare"):
        planner.prepare(None if adls is True else list(adls))
    return planner


# -- worker side ------------------------------------------------------------------------------

def watch_owner(owner_pid: int) -> None:
    """End this worker process when the pool's owner dies, even by SIGKILL (no orphan computes on).

    A daemon thread polls the parent (the owner, or the fork server, which exits as soon as the
    owner dies and the write end of its "alive" pipe closes) and the owner. A worker of the fork
    server also gets ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (Linux) on the server at once. Not a
    spawned worker: the signal follows the death of the parent *thread* that started the worker, and
    an owner's thread (a respawn, a batch run from a thread) may end long before the owner does.
    """
    _release_forkserver_pipe()
    parent = os.getppid()
    if parent != owner_pid and sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent or not _alive(owner_pid):  # died before prctl took effect
        os._exit(0)

    def poll() -> None:
        while os.getppid() == parent and (parent == owner_pid or _alive(owner_pid)):
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=poll, daemon=True, name="watch-owner").start()


def _release_forkserver_pipe() -> None:
    """Close this worker's copy of the fork server's "alive" pipe (multiprocessing hands it to every
    forked child, for the child's own children). Held here, it would keep the server from seeing
    the owner's death, and the server, alive, would keep its workers from getting their PDEATHSIG."""
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    fd = getattr(server, "_forkserver_alive_fd", None)
    if fd is not None:  # None in a spawned worker
        try:
            os.close(fd)
        except OSError:
            pass
        server._forkserver_alive_fd = None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def run_handler(handler: Handler, planner, kind: str, doc) -> dict[str, Any]:
    """One task as a worker runs it: the handler's reply, or the structured error (nothing escapes)."""
    try:
        return handler(planner, kind, doc)
    except AdlMotionError as e:
        return {"summary": e.to_dict()}
    except Exception as e:  # noqa: BLE001 - one bad task must not kill the worker
        return error_reply(ErrorCode.INTERNAL_ERROR, f"planner failed: {type(e).__name__}: {e}; report it")


def _worker_main(conn: Connection, factory, handler, owner_pid: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the owner shuts workers down itself
    try:  # planning is batch work: back to normal priority, below the service's 250 Hz streamer
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass
    watch_owner(owner_pid)
    try:
        handler = resolve(handler)
        planner = resolve(factory)()
    except Exception as e:  # noqa: BLE001 - reported to the owner, which keeps running
        conn.send(("fatal", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        task_id, kind, doc = msg
        out = run_handler(handler, planner, kind, doc)
        try:
            conn.send(("done", task_id, out))
        except (BrokenPipeError, OSError):
            return


# -- owner side -------------------------------------------------------------------------------

@dataclass
class _Task:
    id: int
    kind: str
    doc: Any
    callback: Callback
    submitted: float = field(default_factory=time.monotonic)
    started: float = 0.0


@dataclass
class _Slot:
    proc: Any
    conn: Connection
    ready: bool = False
    ever_ready: bool = False
    pid: int = 0
    task: _Task | None = None
    dead: bool = False
    respawn_at: float = 0.0


def _context(preload: tuple[str, ...]):
    """Spawn, or (``preload``) the fork server that imported ``preload`` once; spawn where there is
    no fork server. The server's preload list is read when it starts: once per owning process."""
    if not preload or "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ctx


class WorkerPool:
    """``n_workers`` processes, each with the Planner ``factory()`` built once, running tasks with
    ``handler(planner, kind, doc)`` (both module-level callables or ``"module:attr"`` strings).

    ``submit`` never blocks: it queues (up to ``queue_max`` waiting; None: no bound) or raises
    ``Busy``; ``callback(reply)`` is called from the pool's thread when the task ends, with the
    handler's dict (plus ``queue_ms``) or the pool's structured error (``{"summary": ...}``:
    ``worker_crashed``, ``worker_timeout`` after ``task_timeout_s`` (None: never), ``shutting_down``,
    ``planner_unavailable``). ``busy_fix``: what the ``Busy`` message tells the caller to do.
    """

    def __init__(self, n_workers: int, factory, handler, *, queue_max: int | None = 8, task_timeout_s: float | None = 300.0,
                 restart_backoff_s: float = 2.0, preload: tuple[str, ...] = (), busy_fix: str = "retry in about a second"):
        if n_workers < 1:
            raise ValueError("n_workers must be >= 1")
        self.n_workers, self.queue_max, self.factory, self.handler = n_workers, queue_max, factory, handler
        self.task_timeout_s, self.restart_backoff_s, self.busy_fix = task_timeout_s, restart_backoff_s, busy_fix
        self._ctx = _context(tuple(preload))
        self._lock = threading.Lock()
        self._pending: deque[_Task] = deque()
        self._slots: list[_Slot] = []
        self._next_id = 0
        self._wake_r, self._wake_w = mp.get_context("spawn").Pipe(duplex=False)
        self._closed = False
        self.start_error: str | None = None
        self._next_spawn = 0.0
        self.replaced = 0
        self.died = 0  # workers that died (each is replaced)
        for _ in range(n_workers):
            self._slots.append(self._spawn())
        self._thread = threading.Thread(target=self._run, name="worker-pool", daemon=True)
        self._thread.start()

    # public ---------------------------------------------------------------------------------
    def submit(self, kind: str, doc, callback: Callback) -> int:
        with self._lock:
            if self._closed:
                raise Busy("the service is shutting down; retry against a running service", code=ErrorCode.SHUTTING_DOWN)
            if self.queue_max is not None and len(self._pending) >= self.queue_max:
                raise Busy(f"all {self.n_workers} planning workers are busy and {len(self._pending)} requests wait; "
                           f"{self.busy_fix}", retry_after_s=1.0, queued=len(self._pending), workers=self.n_workers)
            self._next_id += 1
            self._pending.append(_Task(self._next_id, kind, doc, callback))
            task_id = self._next_id
        self._wake()
        return task_id

    def cancel(self, task_ids) -> int:
        """Drop the tasks of ``task_ids`` that still wait (running ones finish); returns how many."""
        ids = set(task_ids)
        with self._lock:
            kept = deque(t for t in self._pending if t.id not in ids)
            dropped, self._pending = len(self._pending) - len(kept), kept
        return dropped

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {
                "workers": self.n_workers,
                "ready": sum(s.ready for s in self._slots),
                "running": sum(s.task is not None for s in self._slots),
                "queued": len(self._pending),
                "queue_max": self.queue_max,
                "worker_pids": [s.pid for s in self._slots if s.ready],
                "replaced": self.replaced,
                "start_error": self.start_error,
            }

    def wait_ready(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.stats()["ready"] == self.n_workers:
                return True
            time.sleep(0.02)
        return False

    def close(self, timeout: float = 3.0) -> None:
        with self._lock:
            self._closed = True
            pending, self._pending = list(self._pending), deque()
        for t in pending:
            self._finish(t, error_reply(ErrorCode.SHUTTING_DOWN, "the service is shutting down; retry against a running service"))
        self._wake()
        self._thread.join(timeout)
        for s in self._slots:
            try:
                s.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        end = time.monotonic() + timeout
        for s in self._slots:
            s.proc.join(max(0.0, end - time.monotonic()))
            if s.proc.is_alive():
                s.proc.kill()
                s.proc.join(1.0)

    # internals ------------------------------------------------------------------------------
    def _spawn(self) -> _Slot:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, self.factory, self.handler, os.getpid()),
                                 name="adl-motion-worker", daemon=True)
        proc.start()
        child.close()
        return _Slot(proc=proc, conn=parent)

    def _wake(self) -> None:
        try:
            self._wake_w.send_bytes(b"x")
        except OSError:
            pass

    @staticmethod
    def _finish(task: _Task, out: dict) -> None:
        try:
            task.callback(out)
        except Exception:  # noqa: BLE001 - a failing reply must not stop the pool
            pass

    def _run(self) -> None:
        while not self._closed:
            live = [s for s in self._slots if not s.dead]
            waitables = [self._wake_r] + [s.conn for s in live] + [s.proc.sentinel for s in live]
            try:
                ready = wait(waitables, timeout=0.5)
            except OSError:
                ready = []
            if self._wake_r in ready:
                while self._wake_r.poll():
                    self._wake_r.recv_bytes()
            for slot in list(self._slots):
                if slot.dead:
                    continue
                if slot.conn in ready:
                    self._on_message(slot)
                if slot.proc.sentinel in ready or not slot.proc.is_alive():
                    self._on_death(slot)
            self._respawn_dead()
            self._check_timeouts()
            self._dispatch()

    def _on_message(self, slot: _Slot) -> None:
        try:
            msg = slot.conn.recv()
        except (EOFError, OSError):
            return  # the sentinel reports the death
        if msg[0] == "ready":
            slot.ready, slot.ever_ready, slot.pid = True, True, msg[1]
            self.start_error = None
        elif msg[0] == "fatal":
            self.start_error = msg[1]
            self._next_spawn = time.monotonic() + self.restart_backoff_s
        elif msg[0] == "done":
            task, slot.task = slot.task, None
            if task is not None and task.id == msg[1]:
                out = msg[2]
                out.setdefault("queue_ms", (task.started - task.submitted) * 1e3)
                self._finish(task, out)

    def _on_death(self, slot: _Slot) -> None:
        slot.proc.join(0.1)
        if slot.proc.is_alive():
            return
        slot.dead, slot.ready = True, False  # before the reply, so no one sees a dead worker as ready
        self.died += 1
        if slot.task is not None:
            code = slot.proc.exitcode
            self._finish(slot.task, error_reply(
                ErrorCode.WORKER_CRASHED,
                f"the planning worker died (exit code {code}) while serving this request; it has been "
                "replaced, retry the request (if it keeps failing, report it with the request)",
                exit_code=code))
            slot.task = None
        slot.conn.close()
        if not slot.ever_ready and not self.start_error:  # died while starting, before it could say why
            self.start_error = f"a worker exited with code {slot.proc.exitcode} while starting"
            self._next_spawn = time.monotonic() + self.restart_backoff_s
        # A planner that cannot even start is retried with a back-off, not in a tight loop.
        slot.respawn_at = self._next_spawn if self.start_error else 0.0

    def _respawn_dead(self) -> None:
        now = time.monotonic()
        for i, slot in enumerate(self._slots):
            if slot.dead and now >= slot.respawn_at:
                new = self._spawn()
                with self._lock:
                    self._slots[i] = new
                    self.replaced += 1
        if self.start_error and all(s.dead or not s.ready for s in self._slots):
            with self._lock:
                failed, self._pending = list(self._pending), deque()
            for t in failed:
                self._finish(t, error_reply(ErrorCode.PLANNER_UNAVAILABLE, f"the planner cannot start ({self.start_error}); "
                                            "fix the installation and restart the service"))

    def _check_timeouts(self) -> None:
        if self.task_timeout_s is None:
            return
        now = time.monotonic()
        for slot in self._slots:
            if slot.task is not None and now - slot.task.started > self.task_timeout_s:
                task, slot.task = slot.task, None
                slot.proc.kill()
                self._finish(task, error_reply(ErrorCode.WORKER_TIMEOUT, f"planning took over {self.task_timeout_s:.0f} s and "
                                               "was cancelled; lower time_budget_s or simplify the goal"))

    def _dispatch(self) -> None:
        for slot in self._slots:
            if slot.dead or not (slot.ready and slot.task is None and slot.proc.is_alive()):
                continue
            with self._lock:
                if not self._pending:
                    return
                task = self._pending.popleft()
            task.started = time.monotonic()
            slot.task = task
            try:
                slot.conn.send((task.id, task.kind, task.doc))
            except (OSError, BrokenPipeError):
                slot.task = None
                with self._lock:
                    self._pending.appendleft(task)
