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
import json
import os
import queue
import time
from collections import deque
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from core.errors import AdlMotionError, ErrorCode, InvalidInput

from ..process_pool import WorkerPool, prepared_planner
from ..wire import jsonable
from .goalset import Job, load_goal_set
from .judge import chunks, evaluate, judge_docs

JOURNAL_VERSION = 1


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


def _judge_task(planner, kind: str, job_docs: list[dict]) -> dict:
    """A pool worker's task: the verdicts of a chunk of jobs (``judge_docs``)."""
    return {"results": judge_docs(planner, job_docs)}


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
MAX_MEASURED = 10_000


class FeasibilityPool:
    """A reusable pool of ``workers`` processes, each with its Planner built once (``with`` block):
    the one worker pool (``planner/process_pool.py``), its workers forked from a fork server that
    imported the planning stack once (``preload.py``), never from this process.

    ``run_feasibility(..., pool=p)`` uses it instead of starting workers per call (mount sweeps,
    benchmarks); ``warm()`` waits until every worker has built its Planner. ``planner_factory``: what
    each worker calls once to build its Planner (default ``Planner``; pickled by reference).
    ``prepare``: ADL ids (or True: all of Table 1) each worker prepares at start (``Planner.prepare``),
    so the first goal of each ADL costs what the next ones do. A worker that dies (a crash in native
    code, OOM) fails only its own task and is replaced (``restarts`` counts them; ``_run_pool``).
    """

    def __init__(self, workers: int, planner_factory=None, prepare=None):
        self.workers = workers
        self.factory = planner_factory
        self.measured_ms: dict[str, float] = {}  # job key -> its judging time here, for the next batch's order
        self.pool = WorkerPool(workers, partial(prepared_planner, planner_factory, prepare), _judge_task,
                               queue_max=None, task_timeout_s=None, preload=(PRELOAD,))

    def remember(self, jobs: list[Job], results: list[dict]) -> None:
        """Keep plan-mode jobs' judging times (the order of the next batch; reach-mode goals are all
        alike), the most recent ``MAX_MEASURED`` of them."""
        for job, res in zip(jobs, results):
            if job.mode == "plan":
                self.measured_ms.pop(job.key, None)
                self.measured_ms[job.key] = float(res.get("ms", 0.0))
        while len(self.measured_ms) > MAX_MEASURED:
            del self.measured_ms[next(iter(self.measured_ms))]

    @property
    def restarts(self) -> int:
        """Workers that died and are (or are being) replaced."""
        return self.pool.died

    def submit(self, jobs: list[Job], callback) -> int:
        return self.pool.submit("judge", [j.to_dict() for j in jobs], callback)

    def warm(self, timeout_s: float = 600.0) -> "FeasibilityPool":
        if not self.pool.wait_ready(timeout_s):
            raise RuntimeError(f"the feasibility workers did not start within {timeout_s:.0f} s: {self.pool.start_error}")
        return self

    def close(self) -> None:
        self.pool.close()

    def __enter__(self) -> "FeasibilityPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# A task step's cost in plain moves: a pen stroke's dense poses cost about eight moves, a door arc
# three (the per-ADL medians of bench/bench_plan.py); every other step, and a joint or pose goal, one.
_STEP_MOVES = {"stroke": 8.0, "arc": 3.0}
_MOVE_MS = 30.0  # a plain move's planning time, about: the unit of the estimate
_REACH_MS = 2.0


def longest_first(todo: list[Job], measured: dict[str, float] | None = None) -> list[Job]:
    """The jobs, the costliest first (a stable sort on ``cost_estimate_ms``), so that the last goals
    to finish are short ones and no worker idles while another finishes a long goal."""
    return sorted(todo, key=lambda j: cost_estimate_ms(j, measured), reverse=True)


def cost_estimate_ms(job: Job, measured: dict[str, float] | None = None) -> float:
    """A job's expected judging time (ms): what it took when this pool last judged it (``measured``,
    by job key), else a reach-mode goal's 2 ms, a joint or pose goal's one move, an ADL's moves."""
    if measured and job.key in measured:
        return measured[job.key]
    if job.mode == "reach":
        return _REACH_MS
    if job.kind != "adl":
        return _MOVE_MS
    from ..adl_catalog import get_task

    try:
        task = get_task(job.meta["adl"])
    except (AdlMotionError, KeyError):
        return _MOVE_MS
    steps = task.variants[0].steps if task.variants else task.steps
    return _MOVE_MS * sum(_STEP_MOVES.get(st.kind, 1.0) for st in steps)


def _run_pool(todo: list[Job], workers: int, finish, pool: FeasibilityPool | None = None) -> None:
    """Every job answered once through ``finish``, the costliest first, a bounded window of chunks
    in flight.

    A worker that dies fails only its own task (``worker_crashed``) and is replaced; the jobs of
    that task are judged again one at a time (a quarantine, as the Dask engine's): an innocent job
    is answered normally, one that kills its worker again is answered ``internal_error`` with
    ``engine_error: worker_crashed``. A pool that cannot start its planner answers every job
    ``internal_error`` with ``engine_error: planner_unavailable``.
    """
    with contextlib.ExitStack() as stack:
        if pool is None:
            pool = stack.enter_context(FeasibilityPool(min(workers, len(todo))))
        normal = deque(chunks(longest_first(todo, pool.measured_ms), pool.workers))
        suspects: deque[Job] = deque()
        replies: queue.SimpleQueue = queue.SimpleQueue()
        in_flight: dict[object, int] = {}  # a task's own token -> the pool's task id

        def submit(jobs: list[Job], lane: str) -> None:
            token = object()  # the reply may come back before submit returns the id
            in_flight[token] = pool.submit(jobs, lambda out: replies.put((token, jobs, lane, out)))

        def refill() -> None:
            while suspects:  # one job a task: what kills its worker is that job
                submit([suspects.popleft()], "suspect")
            while normal and len(in_flight) < 2 * pool.workers:  # small window: an interruption loses little
                submit(normal.popleft(), "normal")

        try:
            refill()
            while in_flight:
                token, jobs, lane, out = replies.get()
                in_flight.pop(token, None)
                if "results" in out:
                    pool.remember(jobs, out["results"])
                    finish(list(zip(jobs, out["results"])))
                else:
                    err = out.get("summary", {}).get("error", {})
                    if err.get("code") == ErrorCode.WORKER_CRASHED and lane == "normal":
                        suspects.extend(jobs)
                    else:
                        finish([(job, _engine_failed(job, err)) for job in jobs])
                refill()
        except BaseException:  # an interruption: a warm pool is left with no task of this batch waiting
            pool.pool.cancel(in_flight.values())
            raise


def _engine_failed(job: Job, error: dict) -> dict:
    """The verdict of a job the pool, not the planner, answered: its worker died again when the job
    was judged alone, or the pool could not start a planner."""
    code = error.get("code", ErrorCode.INTERNAL_ERROR)
    if code == ErrorCode.WORKER_CRASHED:
        detail = ("the worker process judging this goal died, again when it was judged alone in a new worker: a crash "
                  "in native code or out of memory (a planner bug; report it with this goal)")
    else:
        detail = f"the local pool could not judge this goal: {error.get('message', code)}"
    return {**job.result_meta(), "feasible": False, "reason": "internal_error", "engine_error": str(code), "detail": detail}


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
                      "compared_with_paper": sum(r.get("agrees_with_paper") is not None for r in adl),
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
