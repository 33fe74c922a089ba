"""Shared by the feasibility tests: a planner that crashes its process on one goal, and the check
that a SIGKILLed ``adl-motion feasibility`` leaves no worker process behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import yaml

from planner.api import Planner

ROOT = Path(__file__).resolve().parents[2]
POISON = [0.3, -0.4, -1.1, 0.0, 1.5, 0.4242]  # the joint goal that kills the process judging it


class CrashingPlanner(Planner):
    """The real Planner, except that judging the ``POISON`` joint goal ends the process at once, as a
    segfault in native code would (no exception, no cleanup)."""

    def joints_within_limits(self, q, field):
        if list(q) == POISON:
            os._exit(41)
        return super().joints_within_limits(q, field)


def big_reach_grid(path: Path) -> Path:
    """8000 reach-mode goals: tens of seconds on two workers, so the CLI is killed mid-batch."""
    path.write_text(yaml.safe_dump({"name": "big", "mode": "reach", "goals": [{"id": "g", "grid": {
        "frame": "wheelchair", "x": [0.0, 0.9, 20], "y": [-1.0, 0.0, 20], "z": [0.2, 1.3, 20]}}]}))
    return path


def _alive(p: psutil.Process) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE  # a zombie computes nothing
    except psutil.NoSuchProcess:
        return False


def sigkill_leaves_no_worker(tmp_path: Path, *engine_args: str) -> dict:
    """Run ``feasibility`` on the big grid, SIGKILL it once goals are being journalled, and return
    ``{"descendants": [...], "alive_after": [...], "journal_lines": n}`` (pids)."""
    goals = big_reach_grid(tmp_path / "big.yaml")
    journal = tmp_path / "big.jsonl"
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    log = open(tmp_path / "cli.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "clients.cli", "feasibility", str(goals), "--journal", str(journal),
                             "--no-progress", "--json", *engine_args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=log)
    try:
        end = time.monotonic() + 180
        while time.monotonic() < end:
            assert proc.poll() is None, (tmp_path / "cli.log").read_text()[-2000:]
            if journal.exists() and len(journal.read_text().splitlines()) > 20:
                break
            time.sleep(0.1)
        else:
            raise AssertionError("no goal journalled within 180 s")
        kids = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.1)
        alive = [k.pid for k in kids if _alive(k)]
        for k in kids:  # never leave a stray process to the next test, whatever the verdict
            if _alive(k):
                k.kill()
        return {"descendants": [k.pid for k in kids], "alive_after": alive,
                "journal_lines": len(journal.read_text().splitlines())}
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()


class BrokenPlanner:
    """A planner that cannot be built (a broken installation): every pool worker fails at start."""

    def __init__(self):
        raise ImportError("no module named 'ompl' (a broken installation, on purpose)")


class DiesAtStart:
    """A planner whose construction ends the worker process at once (a crash in native code while
    loading), before the worker can report why."""

    def __init__(self):
        os._exit(3)
