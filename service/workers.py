"""A pool of planning worker *processes* with a bounded queue.

Why processes: planning is CPU-bound Python (OMPL, TOPPRA, FCL callbacks); in threads it would hold
the GIL that the query handlers need (the 250 Hz streamer is a process of its own). Each worker builds its ``Planner``
(robot model and scene) once at start. Why not ``concurrent.futures.ProcessPoolExecutor``: one dead
worker breaks that whole pool; here a dead or hung worker fails only its own request (with a
structured error) and is replaced. Workers are spawned, never forked: the service process runs
zenoh's threads, which a fork would copy in an undefined state.
"""

from __future__ import annotations

import importlib
import json
import multiprocessing as mp
import os
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Callable

import numpy as np

from core.errors import AdlMotionError, error_dict
from planner.feasibility import run_feasibility
from planner.wire import jsonable

DEFAULT_FACTORY = "planner.api:Planner"
Callback = Callable[[dict[str, Any]], None]


class Busy(AdlMotionError):
    code = "busy"


# -- worker side ------------------------------------------------------------------------------

def _load_factory(path: str):
    mod, _, attr = path.partition(":")
    return getattr(importlib.import_module(mod), attr or "Planner")


def _plan_result(planner, doc: dict) -> dict[str, Any]:
    res = planner.plan(doc)
    summary = jsonable(res.to_dict())
    if not res.ok:
        return {"summary": summary}
    traj = res.trajectory()
    arrays = {k: np.ascontiguousarray(np.asarray(traj[k], dtype=float)) for k in ("t", "q", "qd", "qdd")}
    # Serialized here, in the worker, so the service process never spends GIL time on it.
    blob = json.dumps(jsonable(traj), allow_nan=False, separators=(",", ":")).encode()
    meta = {"scene": traj.get("scene") or doc.get("scene") or "default",
            "payload_kg": max(float(doc.get("payload_kg") or 0.0), float(traj.get("payload_kg") or 0.0)),
            "goal": next((k for k in ("adl", "pose", "joints") if k in doc), None),
            # what the gripper carries at the plan's start: the connection to it is verified carrying it too
            "attached_at_start": (traj.get("segments") or [{}])[0].get("attached")}
    return {"summary": summary, "trajectory_json": blob, "dt": float(traj.get("dt", 0.004)), "meta": meta, **arrays}


def run_task(planner, kind: str, doc: dict) -> dict[str, Any]:
    """One task as a worker runs it: its result, or the structured error (nothing escapes)."""
    try:
        if kind == "plan":
            return _plan_result(planner, doc)
        if kind == "feasibility":
            return {"summary": jsonable(run_feasibility(doc, planner=planner))}
        return {"summary": {"ok": False, "error": {"code": "internal_error", "message": f"unknown task {kind}"}}}
    except AdlMotionError as e:
        return {"summary": e.to_dict()}
    except Exception as e:  # noqa: BLE001 - one bad request must not kill the worker
        return {"summary": {"ok": False, "error": {"code": "internal_error",
                                                   "message": f"planner failed: {type(e).__name__}: {e}; report it"}}}


def _orphan_guard(parent: int) -> None:
    while True:  # a worker never outlives the service
        if os.getppid() != parent:
            os._exit(0)
        time.sleep(0.5)


def _worker_main(conn: Connection, factory_path: str, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the service shuts workers down itself
    try:  # planning is batch work: back to normal priority, below the service's 250 Hz streamer
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except OSError:
        pass
    threading.Thread(target=_orphan_guard, args=(parent,), daemon=True).start()
    try:
        planner = _load_factory(factory_path)()
    except Exception as e:  # noqa: BLE001 - reported to the service, which keeps running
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
        out = run_task(planner, kind, doc)
        try:
            conn.send(("done", task_id, out))
        except (BrokenPipeError, OSError):
            return


# -- service side -----------------------------------------------------------------------------

@dataclass
class _Task:
    id: int
    kind: str
    doc: dict
    callback: Callback
    submitted: float = field(default_factory=time.monotonic)
    started: float = 0.0


@dataclass
class _Slot:
    proc: mp.Process
    conn: Connection
    ready: bool = False
    pid: int = 0
    task: _Task | None = None
    dead: bool = False
    respawn_at: float = 0.0


def _error(code: str, message: str, **detail) -> dict[str, Any]:
    return {"summary": error_dict(code, message, **detail)}


class WorkerPool:
    """``submit`` never blocks: it queues (up to ``queue_max`` waiting) or raises ``Busy``."""

    def __init__(self, n_workers: int = 1, queue_max: int = 8, factory: str = DEFAULT_FACTORY,
                 task_timeout_s: float = 300.0, restart_backoff_s: float = 2.0):
        if n_workers < 1:
            raise ValueError("n_workers must be >= 1")
        self.n_workers, self.queue_max, self.factory = n_workers, queue_max, factory
        self.task_timeout_s, self.restart_backoff_s = task_timeout_s, restart_backoff_s
        self._ctx = mp.get_context("spawn")
        self._lock = threading.Lock()
        self._pending: deque[_Task] = deque()
        self._slots: list[_Slot] = []
        self._next_id = 0
        self._wake_r, self._wake_w = self._ctx.Pipe(duplex=False)
        self._closed = False
        self.start_error: str | None = None
        self._next_spawn = 0.0
        self.replaced = 0
        for _ in range(n_workers):
            self._slots.append(self._spawn())
        self._thread = threading.Thread(target=self._run, name="worker-pool", daemon=True)
        self._thread.start()

    # public ---------------------------------------------------------------------------------
    def submit(self, kind: str, doc: dict, callback: Callback) -> int:
        with self._lock:
            if self._closed:
                raise Busy("the service is shutting down; retry against a running service", code="shutting_down")
            if len(self._pending) >= self.queue_max:
                raise Busy(
                    f"all {self.n_workers} planning workers are busy and {len(self._pending)} requests wait; "
                    "retry in about a second, or start the service with more --workers",
                    retry_after_s=1.0, queued=len(self._pending), workers=self.n_workers)
            self._next_id += 1
            self._pending.append(_Task(self._next_id, kind, doc, callback))
            task_id = self._next_id
        self._wake()
        return task_id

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
            st = self.stats()
            if st["ready"] == self.n_workers:
                return True
            time.sleep(0.05)
        return False

    def close(self, timeout: float = 3.0) -> None:
        with self._lock:
            self._closed = True
            pending, self._pending = list(self._pending), deque()
        for t in pending:
            self._finish(t, _error("shutting_down", "the service is shutting down; retry against a running service"))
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
        proc = self._ctx.Process(target=_worker_main, args=(child, self.factory, os.getpid()),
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
            slot.ready, slot.pid = True, msg[1]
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
        if slot.task is not None:
            code = slot.proc.exitcode
            self._finish(slot.task, _error(
                "worker_crashed",
                f"the planning worker died (exit code {code}) while serving this request; it has been "
                "replaced, retry the request (if it keeps failing, report it with the request)",
                exit_code=code))
            slot.task = None
        slot.conn.close()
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
                self._finish(t, _error("planner_unavailable", f"the planner cannot start ({self.start_error}); "
                                       "fix the installation and restart the service"))

    def _check_timeouts(self) -> None:
        now = time.monotonic()
        for slot in self._slots:
            if slot.task is not None and now - slot.task.started > self.task_timeout_s:
                task, slot.task = slot.task, None
                slot.proc.kill()
                self._finish(task, _error("worker_timeout", f"planning took over {self.task_timeout_s:.0f} s and was "
                                          "cancelled; lower time_budget_s or simplify the goal"))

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


class DaskFeasibility:
    """Feasibility requests run on a Dask cluster (``serve --dask``): ``submit`` as ``WorkerPool``'s.

    ``submit`` never blocks: up to ``queue_max`` requests are accepted (two run at a time, each a
    ``run_feasibility`` batch on the cluster, from a thread of this process), past that ``Busy``. The
    planning of ``plan`` requests stays on the service's own worker pool.
    """

    def __init__(self, scheduler: str, workers: int = 1, queue_max: int = 8):
        from concurrent.futures import ThreadPoolExecutor

        from planner.feasibility.dask_runner import DaskEngine  # distributed is imported only for serve --dask

        self.engine = DaskEngine(scheduler, workers=workers)
        self.queue_max = max(1, queue_max)
        self._lock = threading.Lock()
        self._active = 0
        self._closed = False
        self._threads = ThreadPoolExecutor(max_workers=2, thread_name_prefix="dask-feasibility")

    def submit(self, kind: str, doc: dict, callback: Callback) -> None:
        with self._lock:
            if self._closed:
                raise Busy("the service is shutting down; retry against a running service", code="shutting_down")
            if self._active >= self.queue_max:
                raise Busy(f"{self._active} feasibility batches are running or waiting on the Dask cluster; retry later",
                           retry_after_s=5.0, queued=self._active)
            self._active += 1
        self._threads.submit(self._run, doc, callback)

    def _run(self, doc: dict, callback: Callback) -> None:
        try:
            out = {"summary": jsonable(run_feasibility(doc, dask=self.engine))}
        except AdlMotionError as e:
            out = {"summary": e.to_dict()}
        except Exception as e:  # noqa: BLE001 - e.g. the scheduler went away: this request fails, the service runs on
            out = _error("internal_error", f"feasibility on the Dask cluster failed: {type(e).__name__}: {e}")
        finally:
            with self._lock:
                self._active -= 1
        callback(out)

    def stats(self) -> dict[str, Any]:
        return {"scheduler": self.engine.scheduler, "dashboard": self.engine.dashboard(), "workers": self.engine.n_workers(),
                "batches": self._active, "queue_max": self.queue_max}

    def close(self) -> None:
        with self._lock:
            self._closed = True
        self._threads.shutdown(wait=False, cancel_futures=True)
        self.engine.close()
