"""The service's planning workers: the one worker pool (``planner/process_pool.py``) running the
service's tasks (``run_task``: ``plan`` and ``feasibility`` requests), and ``DaskFeasibility``.

The pool's guarantees are the service's: a dead or hung worker fails only its own request (with a
structured error) and is replaced; workers are spawned, never forked (the service process runs
zenoh's threads, which a fork would copy in an undefined state); each builds its ``Planner`` once.
"""

from __future__ import annotations

import json
import threading
from functools import partial
from typing import Any

import numpy as np

from core.errors import AdlMotionError, ErrorCode
from planner.feasibility import run_feasibility
from planner.process_pool import Busy, Callback, error_reply, prepared_planner, run_handler
from planner.process_pool import WorkerPool as _Pool
from planner.wire import jsonable

DEFAULT_FACTORY = "planner.api:Planner"
__all__ = ["Busy", "DEFAULT_FACTORY", "DaskFeasibility", "WorkerPool", "run_task"]


# -- worker side ------------------------------------------------------------------------------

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
    if isinstance(doc.get("scene"), dict):  # an inline scene document: the connection is verified in it too
        meta["scene_document"] = doc["scene"]
    return {"summary": summary, "trajectory_json": blob, "dt": float(traj.get("dt", 0.004)), "meta": meta, **arrays}


def _service_task(planner, kind: str, doc: dict) -> dict[str, Any]:
    if kind == "plan":
        return _plan_result(planner, doc)
    if kind == "feasibility":
        return {"summary": jsonable(run_feasibility(doc, planner=planner))}
    return error_reply(ErrorCode.INTERNAL_ERROR, f"unknown task {kind}")


def run_task(planner, kind: str, doc: dict) -> dict[str, Any]:
    """One task as a worker runs it: its result, or the structured error (nothing escapes)."""
    return run_handler(_service_task, planner, kind, doc)


# -- service side -----------------------------------------------------------------------------

class WorkerPool(_Pool):
    """The service's pool: ``n_workers`` spawned workers running ``run_task``, each with the Planner
    of ``factory`` (``"module:attr"``), prepared for every ADL at start (``Planner.prepare``: about
    half a second, so that no request pays an ADL's first-time work); ``submit`` never blocks: it
    queues (up to ``queue_max`` waiting) or raises ``Busy``."""

    def __init__(self, n_workers: int = 1, queue_max: int = 8, factory: str = DEFAULT_FACTORY,
                 task_timeout_s: float = 300.0, restart_backoff_s: float = 2.0):
        super().__init__(n_workers, partial(prepared_planner, factory, True), _service_task, queue_max=queue_max,
                         task_timeout_s=task_timeout_s,
                         restart_backoff_s=restart_backoff_s,
                         busy_fix="retry in about a second, or start the service with more --workers")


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
                raise Busy("the service is shutting down; retry against a running service", code=ErrorCode.SHUTTING_DOWN)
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
            out = error_reply(ErrorCode.INTERNAL_ERROR, f"feasibility on the Dask cluster failed: {type(e).__name__}: {e}")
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
