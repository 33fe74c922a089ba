"""Running a batch: resume journal, the local process pool, the progress bar, the reply.

``run_feasibility`` judges every goal of a goal set on one engine: this process (``workers=1``), a
pool of local worker processes (``workers=N``), or a Dask cluster (``dask="local"`` or a scheduler
address, ``dask_runner.py``). Whatever the engine, results stream into the same journal, progress
bar and ``on_result`` callback, each goal exactly once, and the reply lists them in goal order.

Determinism: every job's seed is fixed by the goal set (default 1), independent of worker count and
order. Resumable: each finished job is appended (flushed, fsynced) to a JSONL journal keyed by a
hash of the job; a rerun with the same journal skips those jobs.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import multiprocessing as mp
import os
import signal
import sys
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Callable

import numpy as np

from core.errors import InvalidInput

from ..wire import jsonable
from .goalset import Job, load_goal_set
from .judge import chunks, evaluate, judge_docs

JOURNAL_VERSION = 1
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


class Journal:
    """Append-only JSONL of finished jobs: ``{"key", "id", "result"}`` per line, flushed and fsynced
    (once per ``add_many``: a chunk of reach-mode goals costs one fsync, not one per goal)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.done: dict[str, dict] = {}
        if self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a line cut by the interruption: that job is redone
                if isinstance(rec, dict) and "key" in rec and "result" in rec:
                    self.done[rec["key"]] = rec["result"]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        torn = self.path.exists() and self.path.stat().st_size > 0 and not self.path.read_bytes().endswith(b"\n")
        self._f = open(self.path, "a", encoding="utf-8")
        if torn:  # end the line an interruption cut off, so the next record starts clean
            self._f.write("\n")
        if self.path.stat().st_size == 0:
            self._write({"journal": "adl-motion feasibility", "version": JOURNAL_VERSION})

    def _write(self, *recs: dict) -> None:
        self._f.write("".join(json.dumps(r, allow_nan=False, separators=(",", ":"), default=_json_default) + "\n"
                              for r in recs))
        self._f.flush()
        os.fsync(self._f.fileno())

    def add(self, job: Job, result: dict) -> None:
        self.add_many([(job, result)])

    def add_many(self, answered: list[tuple[Job, dict]]) -> None:
        for job, result in answered:
            self.done[job.key] = result
        self._write(*({"key": job.key, "id": job.id, "result": result} for job, result in answered))

    def close(self) -> None:
        self._f.close()


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(type(o).__name__)


def watch_parent(owner_pid: int) -> None:
    """End this worker process when its parent dies, even by SIGKILL (no orphan keeps computing).

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; the kernel sends it when the parent exits (here the
    pool's fork server, which exits as soon as ``owner_pid``, the process that owns the pool, dies
    and the write end of its "alive" pipe closes). Where prctl is missing, a daemon thread polls the
    parent pid.
    """
    _release_forkserver_pipe()
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        ok = sys.platform.startswith("linux") and libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
    except (OSError, AttributeError):
        ok = False
    if os.getppid() != parent or not _alive(owner_pid):  # the parent or the owner died before prctl took effect
        os._exit(0)
    if not ok:
        import threading

        def poll() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(0)

        threading.Thread(target=poll, daemon=True, name="watch-parent").start()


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


_WORKER_PLANNER = None


def _worker_init(owner_pid: int, factory=None) -> None:
    global _WORKER_PLANNER
    from ..kernels import warm

    watch_parent(owner_pid)
    warm()  # already in memory when the fork server preloaded it; loads them from the disk cache otherwise
    if factory is None:
        from ..api import Planner as factory
    _WORKER_PLANNER = factory()


def _worker_eval_many(job_docs: list[dict]) -> list[dict]:
    return judge_docs(_WORKER_PLANNER, job_docs)


def run_feasibility(goals_doc: "dict | str | Path | None" = None, workers: int = 1, *, seed: int | None = None,
                    mode: str | None = None, journal: "str | Path | None" = None, progress: bool = False, planner=None,
                    on_result: Callable[[dict], None] | None = None, pool: "FeasibilityPool | None" = None,
                    dask=None, dask_options: dict | None = None) -> dict:
    """Judge every goal of a goal set; the reply ``{"ok", "results", "summary"}`` (docs/FEASIBILITY.md).

    ``goals_doc``: a document (the goal-set schema, or the service's ``{"goals": [...]}``), a file
    path, or None for the eleven Table 1 ADLs. ``workers`` > 1 uses a local process pool (one
    Planner per worker, built once); ``pool``: a warm ``FeasibilityPool`` instead. ``dask``:
    ``"local"`` (a LocalCluster of ``workers`` processes), a scheduler address
    (``tcp://host:8786``) or an open ``DaskEngine``; ``dask_options``: ``DaskEngine``'s keyword
    options. ``journal``: JSONL file; finished goals found there are not redone. ``planner``: reuse
    this Planner in-process. ``on_result(result)`` is called as each goal
    finishes (in completion order). ``summary.engine`` says which engine ran the batch.
    """
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise InvalidInput(f"--workers must be an integer >= 1, got {workers!r}", code="invalid_arguments", field="workers")
    gs = load_goal_set(goals_doc, seed, mode)
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    with contextlib.ExitStack() as stack:
        engine = None
        if dask is not None:  # connect first: an unreachable scheduler fails before the journal is touched
            from .dask_runner import DaskEngine

            engine = dask if isinstance(dask, DaskEngine) else stack.enter_context(
                DaskEngine(dask, workers=workers, **(dask_options or {})))
        jr = Journal(journal) if journal else None
        if jr is not None:
            stack.callback(jr.close)
        todo: list[Job] = []
        for job in gs.jobs:
            if jr is not None and job.key in jr.done:
                results[job.key] = jr.done[job.key]
            else:
                todo.append(job)
        resumed = len(results)
        bar = stack.enter_context(_Progress(len(gs.jobs), resumed, progress))
        if engine is not None:
            bar.note(engine.banner())

        def finish(answered: list[tuple[Job, dict]]) -> None:
            """Record the answers of one task: journal (one fsync), then progress and ``on_result``."""
            answered = [(job, jsonable(res)) for job, res in answered]
            for job, res in answered:
                results[job.key] = res
            if jr is not None:
                jr.add_many(answered)
            for _, res in answered:
                bar.advance(res)
                if on_result is not None:
                    on_result(res)

        engine_info = None
        if engine is not None:
            engine_info = engine.run(todo, finish)
            workers = engine_info["workers"]
        elif pool is not None and todo:
            _run_pool(todo, pool.workers, finish, pool)
            workers = pool.workers
        elif workers == 1 or len(todo) <= 1:
            if todo and planner is None:
                from ..api import Planner

                planner = Planner()
            for job in todo:
                finish([(job, evaluate(planner, job))])
        else:
            _run_pool(todo, workers, finish)
    ordered = [results[j.key] for j in gs.jobs]
    elapsed = time.perf_counter() - t0
    summary = summarize(ordered)
    summary.update(name=gs.name, source=gs.source, seed=gs.seed, engine="dask" if engine_info else "local", workers=workers,
                   resumed=resumed, computed=len(todo), elapsed_s=round(elapsed, 3),
                   goals_per_s=round(len(todo) / elapsed, 3) if elapsed > 0 and todo else None)
    if engine_info:
        summary["dask"] = engine_info
    if journal:
        summary["journal"] = str(journal)
    return {"ok": True, "results": ordered, "summary": summary}


PRELOAD = "planner.feasibility.preload"


def _pool_context():
    """Workers forked from a fork server that has imported the planning stack (``preload.py``),
    never from this process (a caller may run zenoh or Dask threads); spawned where there is no
    fork server. Each worker dies with this process."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload([PRELOAD])  # read when the server starts: once per process
    return ctx


def _spawn_pool(workers: int, factory=None) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=workers, mp_context=_pool_context(), initializer=_worker_init,
                               initargs=(os.getpid(), factory))


class FeasibilityPool:
    """A reusable pool of ``workers`` processes, each with its Planner built once (``with`` block).

    ``run_feasibility(..., pool=p)`` uses it instead of starting workers per call (mount sweeps,
    benchmarks); ``warm()`` starts every worker and builds its Planner before the first batch.
    ``planner_factory``: what each worker calls once to build its Planner (default ``Planner``;
    pickled by reference). A worker that dies mid-batch (a crash in native code, OOM) breaks the
    executor: the batch replaces it (``restart``) and goes on (``_run_pool``).
    """

    def __init__(self, workers: int, planner_factory=None):
        self.workers = workers
        self.factory = planner_factory
        self.executor = _spawn_pool(workers, planner_factory)
        self.restarts = 0

    def restart(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = _spawn_pool(self.workers, self.factory)
        self.restarts += 1

    def warm(self) -> "FeasibilityPool":
        job = Job("warm", "joints", "reach", {"joints": [0.0, -0.5, -1.0, 0.0, 1.5, 0.0], "seed": 1}).to_dict()
        for f in [self.executor.submit(_worker_eval_many, [job]) for _ in range(2 * self.workers)]:
            f.result()
        return self

    def close(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "FeasibilityPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _run_pool(todo: list[Job], workers: int, finish, pool: FeasibilityPool | None = None) -> None:
    """Every job answered once through ``finish``, a bounded window of chunks in flight.

    A worker that dies breaks the whole executor (``BrokenProcessPool`` for every task in flight).
    The pool is then restarted and the jobs of those tasks are judged again one at a time, alone in
    the pool (a quarantine, as the Dask engine's): an innocent job is answered normally, one that
    breaks the pool again is answered ``internal_error`` with ``engine_error: worker_crashed``.
    """
    with contextlib.ExitStack() as stack:
        if pool is None:
            pool = stack.enter_context(FeasibilityPool(min(workers, len(todo))))
        normal = deque(chunks(todo, pool.workers))
        suspects: deque[Job] = deque()
        pending: dict = {}  # future -> (jobs, lane)

        def refill() -> None:
            if suspects:  # alone in the pool: what breaks it is that job
                if not pending:
                    job = suspects.popleft()
                    pending[pool.executor.submit(_worker_eval_many, [job.to_dict()])] = ([job], "suspect")
                return
            while normal and len(pending) < 2 * pool.workers:  # small window: an interruption loses little
                chunk = normal.popleft()
                pending[pool.executor.submit(_worker_eval_many, [j.to_dict() for j in chunk])] = (chunk, "normal")

        try:
            refill()
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                broken = False
                for f in done:
                    jobs, lane = pending.pop(f)
                    try:
                        out = f.result()
                    except BrokenProcessPool:
                        broken = True
                        if lane == "suspect":
                            finish([(jobs[0], _worker_crashed(jobs[0]))])
                        else:
                            suspects.extend(jobs)
                        continue
                    finish(list(zip(jobs, out)))
                if broken:
                    for jobs, lane in pending.values():  # the rest of the window went down with the pool
                        suspects.extend(jobs)
                    pending.clear()
                    pool.restart()
                refill()
        except BaseException:
            for f in pending:
                f.cancel()
            raise


def _worker_crashed(job: Job) -> dict:
    return {**job.result_meta(), "feasible": False, "reason": "internal_error", "engine_error": "worker_crashed",
            "detail": "the worker process judging this goal died, again when it was judged alone in a new worker: a crash "
                      "in native code or out of memory (a planner bug; report it with this goal)"}


def summarize(results: list[dict]) -> dict:
    by_reason: dict[str, int] = {}
    for r in results:
        by_reason[r["reason"]] = by_reason.get(r["reason"], 0) + 1
    adl = [r for r in results if r.get("kind") == "adl"]
    out = {"n": len(results), "feasible": sum(r["feasible"] for r in results),
           "infeasible": sum(not r["feasible"] for r in results), "by_reason": dict(sorted(by_reason.items()))}
    if adl:
        out["adl"] = {"n": len(adl), "feasible": sum(r["feasible"] for r in adl),
                      "paper_achieved": sum(r.get("paper_verdict") == "achieved" for r in adl),
                      "agree_with_paper": sum(bool(r.get("agrees_with_paper")) for r in adl),
                      "feasible_ids": [r["id"] for r in adl if r["feasible"]]}
    return out


class _Progress:
    """The rich progress bar on stderr (``enabled``), a context manager."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.p = self.lines = None
        if not enabled:
            return
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        console = Console(stderr=True)
        if not console.is_terminal:  # piped or CI: a line per goal with elapsed time instead of a bar
            self.lines = (console, time.monotonic(), done, total)
            return
        self.p = Progress(TextColumn("feasibility"), BarColumn(bar_width=16), MofNCompleteColumn(), TextColumn("{task.fields[last]}"),
                          TimeElapsedColumn(), TimeRemainingColumn(), console=console, transient=False)
        self.p.start()
        self.task = self.p.add_task("goals", total=total, completed=done, last="")

    def note(self, line: str) -> None:
        from rich.markup import escape

        if self.p is not None:
            self.p.console.print(escape(line))
        elif self.lines is not None:
            self.lines[0].print(line, highlight=False, markup=False)

    def advance(self, res: dict) -> None:
        mark = "ok" if res["feasible"] else res["reason"]
        if self.lines is not None:
            console, t0, done, total = self.lines
            self.lines = (console, t0, done + 1, total)
            console.print(f"feasibility {done + 1}/{total} {res['id'][:40]}: {mark} ({time.monotonic() - t0:.0f} s)",
                          highlight=False, markup=False)
        if self.p is not None:
            self.p.update(self.task, advance=1, last=f"{res['id'][:20]}: {mark[:14]}")  # the line fits 80 columns

    def __enter__(self) -> "_Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.p is not None:
            self.p.stop()
