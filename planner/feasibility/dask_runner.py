"""Feasibility batches on a Dask cluster (``feasibility --dask local|tcp://host:8786``, docs/FEASIBILITY.md).

The scheduling is Dask's: this module only cuts the goals into tasks and folds the results back.

- Each Dask worker holds one warm ``Planner``, built once by a worker plugin (``PlannerPlugin``,
  registered idempotently, so a second batch on the same cluster reuses it, and workers that join
  or are restarted later build their own).
- Goals go as tasks of chunks sized to the cluster (``judge.chunks``: a few plan-mode goals one by
  one, larger sweeps and reach-mode goals in runs), with a bounded window in flight, so that a 10^6-goal sweep does
  not sit in the scheduler's memory and an interruption loses little.
- A worker that dies (OOM, SIGKILL, a crash in native code): the scheduler recomputes its tasks
  elsewhere. A task that was on ``distributed.scheduler.allowed-failures`` + 1 dying workers ends
  in ``KilledWorker``: its goals are then sent again one at a time, in a quarantine lane (at most
  one such goal in flight, so it cannot share a worker's fate with another suspect); a goal that
  kills its workers again there is answered ``internal_error`` with its id. The batch never hangs
  on it.
- Results stream back to ``run_feasibility``'s ``finish`` (journal, progress bar, reply): each goal
  is answered exactly once.
"""

from __future__ import annotations

import ctypes
import importlib.util
import logging
import re
from collections import deque
from typing import Callable

import dask
from distributed import Client, LocalCluster, as_completed, get_worker
from distributed.diagnostics.plugin import WorkerPlugin
from distributed.scheduler import KilledWorker

from core.errors import AdlMotionError, InvalidInput

from .goalset import Job
from .judge import chunks, judge_docs

LOCAL = "local"
_ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):\d{1,5}")
# A LocalCluster's housekeeping runs on the cores the planning uses: the system monitor (psutil,
# every 0.5 s in the scheduler and each worker), the nannies' memory monitor (every 0.1 s) and the
# event loops' tick (every 20 ms) cost 6 % of a core idle with one worker, 1.3 % at these
# intervals. A cluster of someone else's (an address) keeps its own settings.
LOCAL_CLUSTER_CONFIG = {"distributed.admin.system-monitor.interval": "2s", "distributed.worker.memory.monitor-interval": "1s",
                        "distributed.admin.tick.interval": "200ms"}
TASK_RETRIES = 2  # an exception in a task (not a worker death, which the scheduler handles): try again


class SchedulerUnreachable(AdlMotionError):
    code = "scheduler_unreachable"


def _default_factory():
    from ..api import Planner

    return Planner


class PlannerPlugin(WorkerPlugin):
    """Builds one Planner per worker process, once (with the compiled kernels loaded)."""

    idempotent = True  # registering it again (the next batch) keeps the workers' Planners

    def __init__(self, factory):
        self.factory = factory
        self.name = plugin_name(factory)
        self.planner = None

    def setup(self, worker) -> None:
        from ..kernels import warm

        quiet_profiler(worker)
        keep_large_arrays_on_the_heap()
        warm()  # loads the kernels from numba's disk cache (compiles them once if it is cold)
        self.planner = self.factory()


# The worker's statistical profiler (distributed.worker.profile) samples the task thread's stack
# every 10 ms from the event loop thread: 100 GIL hand-offs a second away from a CPU-bound planning
# task, and 6-12 % more CPU per goal measured (bench/bench_feasibility.py). Its only reader is the
# dashboard's profile page, which a planning task gains nothing from.
PROFILER_CALLBACKS = ("profile", "profile-cycle")


# The Nanny starts its workers with MALLOC_TRIM_THRESHOLD_=65536 (and leaves it in its own process's
# environment for every later worker, whatever the configuration says then). Setting it turns off
# glibc's dynamic mmap threshold, so every array over 128 KiB (a plan's 2,400 x 6 setpoints) was
# mmapped and unmapped again: Table 1 took 165,000 page faults and 18 % more CPU in a Dask worker
# than in a pool worker (5,000). A worker holds one Planner, not data to give back to the OS: the
# thresholds go to the ceiling glibc's dynamic threshold grows to (32 MiB on 64-bit).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # malloc.h
MMAP_THRESHOLD_BYTES = 32 * 2**20


def keep_large_arrays_on_the_heap() -> bool:
    """glibc's ``mallopt``: large blocks from the heap, kept there when freed; False where there is
    no glibc (the setting is glibc's; other allocators are left alone)."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(mallopt(_M_TRIM_THRESHOLD, 2 * MMAP_THRESHOLD_BYTES))


def quiet_profiler(worker) -> None:
    """Stop the worker's statistical profiler (a worker started with it disabled has none)."""
    for name in PROFILER_CALLBACKS:
        pc = worker.periodic_callbacks.pop(name, None)
        if pc is not None:
            pc.stop()


def plugin_name(factory) -> str:
    return f"adl-motion-planner[{factory.__module__}.{factory.__qualname__}]"


def judge_chunk(name: str, job_docs: list[dict]) -> list[dict]:
    """The task run on a Dask worker: the verdicts of a chunk of jobs with the worker's Planner."""
    return judge_docs(get_worker().plugins[name].planner, job_docs)


def check_address(scheduler: str) -> str:
    if scheduler == LOCAL or (isinstance(scheduler, str) and _ADDRESS.fullmatch(scheduler)):
        return scheduler
    raise InvalidInput(f"--dask {scheduler!r} is not a scheduler address; give `local` (a cluster on this machine, "
                       "--workers processes) or tcp://HOST:PORT of a running `dask scheduler` (default port 8786)",
                       code="invalid_arguments", field="dask", address=str(scheduler))


class DaskEngine:
    """A Dask client, with its own LocalCluster for ``"local"``; a ``with`` block closes both.

    ``workers``: processes of the LocalCluster (one thread each; ignored for an address).
    ``planner_factory``: the class (or function) each worker calls once to build its Planner; it is
    pickled by reference, so it must be importable on the workers. ``connect_timeout_s``: how long to
    try the scheduler; ``workers_timeout_s``: how long to wait for a first worker.
    """

    def __init__(self, scheduler: str = LOCAL, workers: int = 1, *, planner_factory=None, connect_timeout_s: float = 10.0,
                 workers_timeout_s: float = 120.0):
        self.scheduler = check_address(scheduler)
        self.factory = planner_factory or _default_factory()
        self.cluster = None
        self.client = None
        self.has_dashboard = importlib.util.find_spec("bokeh") is not None
        try:
            if scheduler == LOCAL:
                # the scheduler runs in this process; the workers are Nanny-supervised processes that
                # exit as soon as this process dies (their parent-alive pipe closes), even on SIGKILL
                with dask.config.set(LOCAL_CLUSTER_CONFIG):  # the nannies hand it to their workers
                    self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                                                dashboard_address=":0",  # any free port: several clusters may run
                                                silence_logs=logging.ERROR)
                self.client = Client(self.cluster, set_as_default=False)
            else:
                try:
                    self.client = Client(scheduler, timeout=connect_timeout_s, set_as_default=False)
                except (OSError, TimeoutError) as e:
                    raise SchedulerUnreachable(
                        f"cannot reach the Dask scheduler at {scheduler} within {connect_timeout_s:g} s "
                        f"({type(e).__name__}); start one there (`dask scheduler`, and `dask worker {scheduler}` on each "
                        "machine) or fix --dask", field="dask", address=scheduler, timeout_s=connect_timeout_s) from None
            try:
                self.client.wait_for_workers(1, timeout=workers_timeout_s)
            except TimeoutError:
                raise SchedulerUnreachable(f"the Dask scheduler at {scheduler} has no worker after {workers_timeout_s:g} s; "
                                           f"start workers (`dask worker {scheduler}`)", code="no_dask_workers",
                                           field="dask", address=scheduler) from None
            self.client.register_plugin(PlannerPlugin(self.factory))
        except BaseException:
            self.close()
            raise

    # -- what the reply and the banner say -------------------------------------------------------
    def address(self) -> str:
        return self.client.scheduler_info()["address"]

    def dashboard(self) -> str | None:
        """The dashboard's address; None when there is none (the scheduler's HTTP server serves
        the dashboard pages only where bokeh is installed, which this project does not pin)."""
        services = self.client.scheduler_info().get("services", {})
        if "dashboard" not in services or (self.cluster is not None and not self.has_dashboard):
            return None
        return self.client.dashboard_link

    def n_workers(self) -> int:
        return max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))

    def banner(self) -> str:
        dash = self.dashboard()
        return (f"Dask scheduler {self.address()} ({self.n_workers()} worker thread(s)); "
                + (f"dashboard {dash}" if dash else "no dashboard (bokeh is not installed)"))

    # -- a batch -----------------------------------------------------------------------------------
    def run(self, todo: list[Job], finish: Callable[[list[tuple[Job, dict]]], None]) -> dict:
        """Answer every job once through ``finish([(job, result), ...])`` (one call per task); the
        reply's ``summary.dask``."""
        n = self.n_workers()
        info = {"scheduler": self.scheduler if self.scheduler != LOCAL else f"local ({self.address()})",
                "dashboard": self.dashboard(), "workers": n, "tasks": 0, "resubmitted": 0, "killed_goals": []}
        normal = deque(chunks(todo, n))
        suspects: deque[Job] = deque()  # goals of a task that ended in KilledWorker: one in flight at a time
        window = 2 * n + 2
        pending: dict = {}  # future -> (jobs, lane)
        done: set[str] = set()
        ac = as_completed(loop=self.client.loop)

        def submit(jobs: list[Job], lane: str) -> None:
            fut = self.client.submit(judge_chunk, plugin_name(self.factory), [j.to_dict() for j in jobs],
                                     pure=False, retries=TASK_RETRIES)
            pending[fut] = (jobs, lane)
            info["tasks"] += 1
            ac.add(fut)

        def refill() -> None:
            if suspects and not any(lane == "suspect" for _, lane in pending.values()):
                submit([suspects.popleft()], "suspect")
            while normal and len(pending) < window:
                submit(normal.popleft(), "normal")

        def answer(answered: list[tuple[Job, dict]]) -> None:
            fresh = [(job, res) for job, res in answered if job.key not in done]  # once, whatever the scheduler did
            done.update(job.key for job, _ in fresh)
            if fresh:
                finish(fresh)

        try:
            refill()
            while pending:
                fut = next(ac)
                jobs, lane = pending.pop(fut)
                try:  # result(), not status: a finished result lost with its worker is recomputed first
                    out, exc = fut.result(), None
                except Exception as e:  # noqa: BLE001 - KilledWorker, or the task raised TASK_RETRIES + 1 times
                    out, exc = None, e
                if exc is None:
                    answer(list(zip(jobs, out)))
                elif isinstance(exc, KilledWorker) and lane == "normal":
                    suspects.extend(jobs)
                    info["resubmitted"] += len(jobs)
                else:
                    answer([(job, _task_failed(job, exc)) for job in jobs])
                    if isinstance(exc, KilledWorker):
                        info["killed_goals"].extend(job.id for job in jobs)
                fut.release()
                refill()
        except BaseException:
            self.client.cancel(list(pending))
            raise
        return info

    def close(self) -> None:
        for part in (self.client, self.cluster):
            if part is not None:
                try:
                    part.close()
                except Exception:  # noqa: BLE001 - closing a cluster that is already gone
                    pass

    def __enter__(self) -> "DaskEngine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _task_failed(job: Job, exc: BaseException | None) -> dict:
    if isinstance(exc, KilledWorker):
        detail = (f"the worker process judging this goal died every time it was tried (KilledWorker: {exc}); a crash in "
                  "native code or out of memory (a planner bug; report it with this goal)")
    else:
        detail = f"the Dask task failed {TASK_RETRIES + 1} times: {type(exc).__name__}: {exc} (report it)"
    return {**job.result_meta(), "feasible": False, "reason": "internal_error", "detail": detail,
            "engine_error": "killed_worker" if isinstance(exc, KilledWorker) else "task_failed"}


__all__ = ["DaskEngine", "PlannerPlugin", "SchedulerUnreachable", "check_address", "judge_chunk", "LOCAL"]
