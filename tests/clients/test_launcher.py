"""clients/launcher.py: a child started with ``die_with_parent`` does not outlive its parent, even a parent
killed with SIGKILL (which runs no clean-up); the test harness starts its processes the same way."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from harness.procs import ROOT, free_port


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is dead (its parent, init here, reaps it)
        return f.read().split(")")[-1].split()[0] != "Z"


def test_a_harness_child_waiting_for_its_service_dies_with_its_sigkilled_parent(tmp_path):
    """The child is a simulated arm still waiting for its service: SIGTERM (the parent-death signal) ends
    that wait too, not only a running arm."""
    # the parent: spawns a simulated arm that waits 60 s for a service that never comes, says its pid, sleeps
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from harness.procs import spawn
        child = spawn(["sim-arm", "--connect", "tcp/127.0.0.1:{free_port()}", "--wait", "60"], Path({str(tmp_path / 'arm.log')!r}))
        print(child.pid, flush=True)
        time.sleep(120)
        """)], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE, text=True)
    try:
        child = int(parent.stdout.readline())
        time.sleep(1.0)
        assert _alive(child)  # it runs while its parent does
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        end = time.monotonic() + 20
        while _alive(child) and time.monotonic() < end:
            time.sleep(0.1)
        assert not _alive(child), "the child outlived its SIGKILLed parent"
    finally:
        parent.kill()
        parent.wait(10)
        if "child" in locals() and _alive(child):
            os.kill(child, signal.SIGKILL)
