"""Fan a feasibility batch out over several ``adl-motion serve`` instances (docs/FEASIBILITY.md).

One zenoh client session per instance endpoint (so each query reaches exactly that instance), one
goal per query (``adl/<arm>/feasibility`` with ``{"goals": [goal]}``), ``slots`` queries in flight
per instance. Each instance's liveliness token (``adl/<arm>/alive/service``) is watched on its own
session: when it disappears, or a query fails (no reply, timeout, worker crash, busy, shutdown),
the goal goes back to the queue and another instance answers it. Results are keyed by job, first
answer wins: every goal is answered exactly once (a late duplicate is counted and dropped).

Used by ``run_feasibility(..., service=[endpoints])`` and ``adl-motion feasibility --service E``.
"""

from __future__ import annotations

import queue
import threading
import time
from typing import Callable

from planner.errors import InvalidInput

RETRYABLE = {"service_unavailable", "timeout", "worker_crashed", "worker_timeout", "busy", "shutting_down",
             "reply_error", "invalid_reply", "planner_unavailable", "internal_error"}
_GOAL_KEYS = ("id", "adl", "pose", "frame", "joints", "payload_kg", "scene", "start")


def wire_goal(job) -> dict:
    """The job as the service's goal document (``service/protocol.py`` GoalDoc)."""
    req = job.request
    if job.mode != "plan":
        raise InvalidInput(f"goal {job.id!r}: mode {job.mode!r} cannot go through the service (its feasibility request "
                           "has no 'mode'); run it locally or use mode plan", field="mode")
    if int(req.get("seed", 1)) != 1 or any(k in req for k in ("planner", "time_budget_s")):
        raise InvalidInput(f"goal {job.id!r}: the service's feasibility request takes no seed/planner/time_budget_s (it plans "
                           "with seed 1 and the defaults); drop them or run locally", field="seed")
    return {"id": job.id, **{k: req[k] for k in _GOAL_KEYS if k in req and k != "id"}}


class _Instance:
    def __init__(self, endpoint: str, arm: str, timeout_s: float):
        from .client import Client

        self.endpoint = endpoint
        self.client = Client(connect=endpoint, arm=arm, timeout_s=timeout_s)
        self.alive = threading.Event()
        self.alive.set()
        self.answered = 0
        self.failures = 0
        ll = self.client.session.liveliness()
        self._sub = ll.declare_subscriber(self.client.keys.alive_service, self._on_token, history=True)

    def _on_token(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            self.alive.clear()
        else:
            self.alive.set()

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001
            pass
        try:
            self.client.close()
        except Exception:  # noqa: BLE001
            pass


def fan_out(endpoints: list[str], jobs: list, finish: Callable, *, arm: str = "xarm6", timeout_s: float = 300.0,
            slots: int = 1, max_attempts: int = 5, connect_wait_s: float = 10.0, on_dispatch: Callable | None = None) -> dict:
    """Answer every job once through the instances at ``endpoints``; ``finish(job, result)`` per job."""
    from .client import ServiceError

    if not endpoints:
        raise InvalidInput("give at least one --service endpoint", field="service")
    docs = {j.key: wire_goal(j) for j in jobs}  # refuse what the service cannot take, before anything is sent
    instances: list[_Instance] = []
    errors = []
    for ep in dict.fromkeys(endpoints):
        try:
            inst = _Instance(ep, arm, timeout_s)
        except ServiceError as e:
            errors.append(f"{ep}: {e.message}")
            continue
        end = time.monotonic() + connect_wait_s
        while not inst.client.service_alive(timeout=1.0) and time.monotonic() < end:
            time.sleep(0.1)  # a fresh session may not have the routes of the tokens yet
        if not inst.client.service_alive(timeout=1.0):
            errors.append(f"{ep}: no adl-motion service token")
            inst.close()
            continue
        instances.append(inst)
    if not instances:
        raise InvalidInput("no adl-motion service answers at " + "; ".join(errors) + "; start `adl-motion serve --listen E`",
                           code="service_unavailable", field="service")
    work: queue.Queue = queue.Queue()
    for j in jobs:
        work.put(j)
    lock = threading.Lock()
    finish_lock = threading.Lock()  # finish() writes the journal and the progress bar: one at a time
    done: set[str] = set()
    attempts: dict[str, int] = {}
    stats = {"instances": [i.endpoint for i in instances], "unreachable": errors, "retried": 0, "duplicates": 0, "failed": 0}
    all_done = threading.Event()
    if not jobs:
        all_done.set()

    def record(job, res: dict) -> None:
        with lock:
            if job.key in done:
                stats["duplicates"] += 1
                return
            done.add(job.key)
            last = len(done) == len(jobs)
        with finish_lock:
            finish(job, res)
        if last:
            all_done.set()

    def give_up_or_retry(job, why: str) -> None:
        with lock:
            n = attempts[job.key] = attempts.get(job.key, 0) + 1
            stats["retried"] += 1
        if n >= max_attempts or not any(i.alive.is_set() for i in instances):
            stats["failed"] += 1
            record(job, {**_meta(job), "feasible": False, "reason": "service_unavailable",
                         "detail": f"no service instance answered after {n} attempts ({why})"})
        else:
            work.put(job)

    def slot(inst: _Instance) -> None:
        while not all_done.is_set():
            if not inst.alive.is_set():
                return
            try:
                job = work.get(timeout=0.2)
            except queue.Empty:
                continue
            if job.key in done:
                continue
            if on_dispatch is not None:
                on_dispatch(inst.endpoint, job)
            try:
                reply = inst.client.feasibility([docs[job.key]], timeout=timeout_s)
                res = reply["results"][0]
            except ServiceError as e:
                inst.failures += 1
                if e.code == "service_unavailable" or not inst.alive.is_set():
                    inst.alive.clear()
                if e.code in RETRYABLE or not inst.alive.is_set():
                    give_up_or_retry(job, f"{inst.endpoint}: {e.code}")
                    if e.code == "busy":
                        time.sleep(0.5)
                    continue
                record(job, {**_meta(job), "feasible": False, "reason": e.code, "detail": e.message, "served_by": inst.endpoint})
                continue
            except (KeyError, IndexError, TypeError) as e:
                give_up_or_retry(job, f"{inst.endpoint}: malformed reply ({e})")
                continue
            inst.answered += 1
            record(job, {**res, **_meta(job), "served_by": inst.endpoint})

    threads = [threading.Thread(target=slot, args=(inst,), daemon=True, name=f"fanout-{inst.endpoint}-{k}")
               for inst in instances for k in range(max(1, slots))]
    for t in threads:
        t.start()
    try:
        while not all_done.wait(0.2):
            if not any(t.is_alive() for t in threads):
                # every instance is gone: answer what is left as unavailable (still exactly once)
                while True:
                    try:
                        job = work.get_nowait()
                    except queue.Empty:
                        break
                    stats["failed"] += 1
                    record(job, {**_meta(job), "feasible": False, "reason": "service_unavailable",
                                 "detail": "every service instance went away before answering this goal"})
                if not all_done.is_set():
                    for j in jobs:
                        if j.key not in done:
                            stats["failed"] += 1
                            record(j, {**_meta(j), "feasible": False, "reason": "service_unavailable",
                                       "detail": "every service instance went away before answering this goal"})
                break
    finally:
        all_done.set()
        for t in threads:
            t.join(1.0)
        stats["answered_by"] = {i.endpoint: i.answered for i in instances}
        stats["dead"] = [i.endpoint for i in instances if not i.alive.is_set()]
        for i in instances:
            i.close()
    return stats


def _meta(job) -> dict:
    out = {"id": job.id, "kind": job.kind, "mode": job.mode}
    out.update({k: v for k, v in job.meta.items() if k not in ("entry",)})
    return out


__all__ = ["fan_out", "wire_goal"]
