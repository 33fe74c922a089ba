"""Fan a feasibility batch out over ``adl-motion serve`` instances found through zenoh (docs/FEASIBILITY.md).

*Sources* are the zenoh sessions instances are discovered through: one client session per
``--service`` endpoint (an instance's own listen endpoint) or ``--router`` endpoint (a zenoh router
the instances connect to), or one session from a zenoh config file (``--config``). Every source is
treated alike: a liveliness get and a liveliness subscriber (with history) on
``adl/<arm>/alive/service/*`` name the instances it reaches; an instance seen through several
sources is used once. Instances that appear later get work; an instance whose token disappears is
dropped, its queries in flight are cancelled and their goals go back to the queue for the others.

Each goal is one query on ``adl/<arm>/instances/<id>/feasibility`` (``{"goals": [goal]}``), with
``slots`` queries in flight per instance (default: its number of planning workers, from its
``service/status``). A failed query (no reply, timeout, worker crash, busy, shutdown) puts the
goal back in the queue. Results are keyed by goal, the first answer wins: every goal is answered
exactly once (``finish`` is called once per goal; a late duplicate is counted and dropped).

Used by ``run_feasibility(..., service=[endpoints], service_options={...})`` and
``adl-motion feasibility --service E | --router E | --config FILE.json5``.
"""

from __future__ import annotations

import queue
import threading
import time
from pathlib import Path
from typing import Callable

from planner.errors import InvalidInput

RETRYABLE = {"service_unavailable", "timeout", "worker_crashed", "worker_timeout", "busy", "shutting_down",
             "reply_error", "invalid_reply", "planner_unavailable", "internal_error"}
_REQUEST_KEYS = ("adl", "pose", "frame", "joints", "payload_kg", "start", "seed", "planner", "time_budget_s")


def wire_goal(job) -> dict:
    """The job as the service's feasibility goal document (``service/protocol.py`` FeasibilityGoalDoc).

    Everything a local run uses goes along: mode, seed, planner, time budget, payload, and the body
    size / mount variant as ``user_size`` / ``mount`` with the base ``scene`` (the local request's
    scene is then a generated file on this machine; the instance generates its own).
    """
    req, meta = job.request, job.meta
    doc: dict = {"id": job.id, "mode": job.mode}
    doc.update({k: req[k] for k in _REQUEST_KEYS if k in req})
    if "user_size" in meta or "mount_pose" in meta:
        if meta.get("scene"):
            doc["scene"] = meta["scene"]
    elif "scene" in req:
        doc["scene"] = req["scene"]
    if "user_size" in meta:
        doc["user_size"] = meta["user_size"]
    if "mount_pose" in meta:
        doc["mount"] = {"id": str(meta["mount"]), **meta["mount_pose"]}
    elif "mount" in meta:
        doc["mount"] = "default"
    return doc


class _Source:
    """One zenoh session instances are discovered through; ``seen`` = ids whose token it sees now."""

    def __init__(self, name: str, field: str, client):
        self.name, self.field, self.client = name, field, client
        self.seen: set[str] = set()
        self.sub = None

    def close(self) -> None:
        for f in (lambda: self.sub.undeclare(), self.client.close):
            try:
                f()
            except Exception:  # noqa: BLE001
                pass


class _Instance:
    def __init__(self, iid: str, source: _Source, late: bool):
        self.id, self.source, self.late = iid, source, late
        self.alive = True
        self.gone = threading.Event()
        self.inflight: dict[int, "_Attempt"] = {}


class _Attempt:
    def __init__(self, job, inst: _Instance):
        import zenoh

        self.job, self.inst = job, inst
        self.cancel = zenoh.CancellationToken()
        self.abandoned = False


def _open_sources(endpoints, routers, config_file, arm: str, timeout_s: float) -> tuple[list[_Source], list[str]]:
    from .client import Client, ServiceError

    specs = [(ep, "service", {"connect": ep}) for ep in dict.fromkeys(endpoints or [])]
    specs += [(ep, "router", {"connect": ep}) for ep in dict.fromkeys(routers or [])]
    if config_file:
        if not Path(config_file).is_file():
            raise InvalidInput(f"zenoh config file {str(config_file)!r} not found; give an existing json5 file "
                               "(docs/FEASIBILITY.md has a client config)", code="invalid_arguments", field="config")
        specs.append((str(config_file), "config", {"config_file": str(config_file)}))
    if not specs:
        raise InvalidInput("give at least one --service or --router endpoint, or a zenoh --config file",
                           code="invalid_arguments", field="service")
    sources, errors = [], []
    for name, fld, kw in specs:
        try:
            sources.append(_Source(name, fld, Client(arm=arm, timeout_s=timeout_s, **kw)))
        except ServiceError as e:
            errors.append((name, fld, e.message.split(" (")[0]))
        except Exception as e:  # noqa: BLE001 - e.g. a config zenoh cannot parse
            errors.append((name, fld, f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"))
    if not sources:
        name, fld, _ = errors[0]
        what = {"router": "the zenoh router", "config": "the zenoh config's endpoints",
                "service": "the adl-motion service"}
        fixes = {"router": "start the router there (`adl-motion router --listen tcp/0.0.0.0:7447` or `zenohd`) or fix --router",
                 "config": "fix the connect endpoints in the config file",
                 "service": "start `adl-motion serve --listen E` there or fix --service"}
        raise InvalidInput("cannot reach " + "; ".join(f"{what[f]} at {n}" for n, f, _ in errors) + f"; {fixes[fld]}",
                           code="service_unavailable", field=fld, unreachable=[n for n, _, _ in errors])
    return sources, [f"{n}: {m}" for n, _, m in errors]


def fan_out(endpoints: list[str] | None, jobs: list, finish: Callable, *, routers: list[str] | None = None,
            config_file: str | None = None, arm: str = "xarm6", timeout_s: float = 300.0, slots: int | None = None,
            max_attempts: int = 5, connect_wait_s: float = 10.0, on_dispatch: Callable | None = None) -> dict:
    """Answer every job exactly once through the instances discovered via the sources; ``finish(job, result)`` per job.

    ``endpoints`` / ``routers``: zenoh endpoints to open a client session to; ``config_file``: one session
    from a zenoh config. ``slots``: queries in flight per instance (default: its workers). ``connect_wait_s``:
    how long to wait for a first instance, and for a new one once every instance has gone.
    ``on_dispatch(instance_id, job)`` is called before each query (tests).
    """
    if slots is not None and (not isinstance(slots, int) or slots < 1):
        raise InvalidInput(f"slots must be an integer >= 1, got {slots!r}", code="invalid_arguments", field="slots")
    docs = {j.key: wire_goal(j) for j in jobs}
    sources, unreachable = _open_sources(endpoints, routers, config_file, arm, timeout_s)
    return _FanOut(sources, unreachable, jobs, docs, finish, arm=arm, timeout_s=timeout_s, slots=slots,
                   max_attempts=max_attempts, wait_s=connect_wait_s, on_dispatch=on_dispatch).run()


class _FanOut:
    def __init__(self, sources, unreachable, jobs, docs, finish, *, arm, timeout_s, slots, max_attempts, wait_s, on_dispatch):
        from service.config import Keys

        self.sources, self.jobs, self.docs, self.finish = sources, jobs, docs, finish
        self.keys = Keys(arm)
        self.timeout_s, self.slots, self.max_attempts, self.wait_s = timeout_s, slots, max_attempts, wait_s
        self.on_dispatch = on_dispatch
        self.lock = threading.Lock()
        self.finish_lock = threading.Lock()  # finish() writes the journal and the progress bar: one at a time
        self.work: queue.Queue = queue.Queue()
        self.events: queue.Queue = queue.Queue()  # (source, "put" | "delete", id) from zenoh's threads
        self.instances: dict[str, _Instance] = {}  # the current instance of each id (alive or dropped)
        self.done: set[str] = set()
        self.attempts: dict[str, int] = {}
        self.answered_by: dict[str, int] = {}
        self.threads: list[threading.Thread] = []
        self.all_done = threading.Event()
        self.started = False
        self.stats = {"sources": [s.name for s in sources], "unreachable": unreachable, "instances": [], "via": {},
                      "joined_late": [], "dead": [], "retried": 0, "duplicates": 0, "failed": 0}

    # -- membership (zenoh callbacks only queue events; the run loop applies them) ----------------
    def _watch(self, src: _Source) -> None:
        import zenoh

        prefix = self.keys.alive_instance("")

        def on_token(sample) -> None:
            iid = str(sample.key_expr)[len(prefix):]
            if iid and "/" not in iid:
                self.events.put((src, "delete" if sample.kind == zenoh.SampleKind.DELETE else "put", iid))

        ll = src.client.session.liveliness()
        src.sub = ll.declare_subscriber(self.keys.alive_instance("*"), on_token, history=True)
        for r in ll.get(self.keys.alive_instance("*"), timeout=2.0):  # belt and braces: the tokens known now
            if r.ok is not None:
                on_token(r.ok)

    def _apply(self, src: _Source, kind: str, iid: str) -> None:
        if kind == "put":
            src.seen.add(iid)
            inst = self.instances.get(iid)
            if inst is None or not inst.alive:
                self._join(iid, src)
            return
        src.seen.discard(iid)
        inst = self.instances.get(iid)
        if inst is None or not inst.alive or inst.source is not src:
            return
        self._drop(inst, f"its token adl/{self.keys.arm}/alive/service/{iid} disappeared")
        other = next((s for s in self.sources if iid in s.seen), None)
        if other is not None:  # still reachable through another source (its route through this one broke)
            self._join(iid, other)

    def _join(self, iid: str, src: _Source) -> None:
        inst = _Instance(iid, src, late=self.started)
        with self.lock:
            self.instances[iid] = inst
        if iid not in self.stats["instances"]:
            self.stats["instances"].append(iid)
            if inst.late:
                self.stats["joined_late"].append(iid)
        self.stats["via"][iid] = src.name
        t = threading.Thread(target=self._serve, args=(inst,), daemon=True, name=f"fanout-{iid}")
        self.threads.append(t)
        t.start()

    def _drop(self, inst: _Instance, why: str) -> None:
        with self.lock:
            inst.alive = False
            pending = list(inst.inflight.values())
            for a in pending:
                a.abandoned = True
        inst.gone.set()
        if inst.id not in self.stats["dead"]:
            self.stats["dead"].append(inst.id)
        for a in pending:
            a.cancel.cancel()  # the query ends now; its goal is asked elsewhere
            self._retry(a.job, f"{inst.id}: {why}")

    # -- results ----------------------------------------------------------------------------
    def _record(self, job, res: dict) -> bool:
        with self.lock:
            if job.key in self.done:
                self.stats["duplicates"] += 1
                return False
            self.done.add(job.key)
            last = len(self.done) == len(self.jobs)
        with self.finish_lock:
            self.finish(job, res)
        if last:
            self.all_done.set()
        return True

    def _fail(self, job, detail: str) -> None:
        if self._record(job, {**job.result_meta(), "feasible": False, "reason": "service_unavailable", "detail": detail}):
            with self.lock:
                self.stats["failed"] += 1

    def _retry(self, job, why: str) -> None:
        with self.lock:
            if job.key in self.done:
                return
            n = self.attempts[job.key] = self.attempts.get(job.key, 0) + 1
            self.stats["retried"] += 1
        if n >= self.max_attempts:
            self._fail(job, f"no service instance answered after {n} attempts ({why})")
        else:
            self.work.put(job)

    # -- one instance ------------------------------------------------------------------------
    def _serve(self, inst: _Instance) -> None:
        n = self.slots or self._workers_of(inst)
        for k in range(1, n):
            t = threading.Thread(target=self._slot, args=(inst,), daemon=True, name=f"fanout-{inst.id}-{k}")
            self.threads.append(t)
            t.start()
        self._slot(inst)

    def _workers_of(self, inst: _Instance) -> int:
        from .client import ServiceError

        try:
            st = inst.source.client.request(self.keys.instance(inst.id, "service/status"), None, timeout=5.0)
            return max(1, min(64, int(st["workers"]["workers"])))
        except (ServiceError, KeyError, TypeError, ValueError):
            return 1

    def _slot(self, inst: _Instance) -> None:
        from .client import ServiceError

        key = self.keys.instance(inst.id, "feasibility")
        backoff = 0.25
        while not self.all_done.is_set() and inst.alive:
            try:
                job = self.work.get(timeout=0.2)
            except queue.Empty:
                continue
            with self.lock:
                if job.key in self.done:
                    continue
                if not inst.alive:  # dropped while this slot waited: not an attempt
                    self.work.put(job)
                    return
                att = _Attempt(job, inst)
                inst.inflight[id(att)] = att
            if self.on_dispatch is not None:
                self.on_dispatch(inst.id, job)
            res = err = None
            try:
                reply = inst.source.client.request(key, {"goals": [self.docs[job.key]]}, timeout=self.timeout_s,
                                                   cancel=att.cancel)
                res = reply["results"][0]
                if not isinstance(res, dict):
                    raise TypeError(f"result is {type(res).__name__}")
            except ServiceError as e:
                err = e
            except (KeyError, IndexError, TypeError) as e:
                err = ServiceError("invalid_reply", f"malformed reply ({e})")
            with self.lock:
                inst.inflight.pop(id(att), None)
                abandoned = att.abandoned
            if res is not None:
                backoff = 0.25
                if self._record(job, {**res, **job.result_meta(), "served_by": inst.id}):
                    with self.lock:
                        self.answered_by[inst.id] = self.answered_by.get(inst.id, 0) + 1
                continue
            if abandoned:
                continue  # the drop already put the goal back
            if err.code not in RETRYABLE:  # the service judged the request itself: that is this goal's answer
                self._record(job, {**job.result_meta(), "feasible": False, "reason": err.code, "detail": err.message,
                                   "served_by": inst.id})
                continue
            self._retry(job, f"{inst.id}: {err.code}")
            if err.code in ("service_unavailable", "busy", "shutting_down", "planner_unavailable"):
                # no reply usually means the instance just died (its token goes a moment later): pause
                # this slot instead of burning the next goals' attempts on it
                inst.gone.wait(backoff)
                backoff = min(4.0, backoff * 2)

    # -- the batch ----------------------------------------------------------------------------
    def _drain_events(self, timeout: float) -> None:
        try:
            ev = self.events.get(timeout=timeout)
        except queue.Empty:
            return
        while True:
            self._apply(*ev)
            try:
                ev = self.events.get_nowait()
            except queue.Empty:
                return

    def _alive(self) -> list[_Instance]:
        with self.lock:
            return [i for i in self.instances.values() if i.alive]

    def run(self) -> dict:
        try:
            if not self.jobs:
                self.all_done.set()
                return self._finish_stats()
            for src in self.sources:
                self._watch(src)
            end = time.monotonic() + self.wait_s
            while not self._alive() and time.monotonic() < end:
                self._drain_events(0.1)
            if not self._alive():
                names = ", ".join(f"{s.name} ({s.field})" for s in self.sources)
                raise InvalidInput(f"no adl-motion serve instance found through {names}: no liveliness token "
                                   f"adl/{self.keys.arm}/alive/service/<id> within {self.wait_s:g} s; start "
                                   "`adl-motion serve` (connected to this router, e.g. `--config peer-to-router.json5`), "
                                   "check --arm, or check that the instances run a version with per-instance keys",
                                   code="service_unavailable", field=self.sources[0].field,
                                   sources=[s.name for s in self.sources])
            self.started = True
            for j in self.jobs:
                self.work.put(j)
            lonely_since = None
            while not self.all_done.is_set():
                self._drain_events(0.1)
                if self._alive():
                    lonely_since = None
                    continue
                lonely_since = lonely_since or time.monotonic()
                if time.monotonic() - lonely_since >= self.wait_s:
                    # every instance went away and none came back: answer what is left (still exactly once)
                    for j in self.jobs:
                        if j.key not in self.done:
                            self._fail(j, f"every service instance went away before answering this goal (none "
                                          f"returned within {self.wait_s:g} s)")
                    break
            return self._finish_stats()
        finally:
            self.all_done.set()
            for s in self.sources:
                s.close()  # ends any query still in flight
            for t in self.threads:
                t.join(1.0)

    def _finish_stats(self) -> dict:
        s = self.stats
        s["answered_by"] = {i: self.answered_by.get(i, 0) for i in s["instances"]}
        return s


__all__ = ["fan_out", "wire_goal"]
