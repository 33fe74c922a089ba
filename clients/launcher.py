"""Child processes of the launchers (``demo``, ``ui --with-sim``) that fail loudly and leave no orphans.

- ``require_free`` checks that a launcher's port is free before anything starts: a launcher never
  attaches to a service it did not start (another ``serve`` on 7447 would otherwise answer).
- ``Children`` starts each child in its own process group with its output in a log file. If one
  dies while the launcher runs, its last log lines go to stderr at once and the launcher's main
  thread is interrupted; leaving the ``with`` block then raises ``ChildExited`` (exit code 2).
- Children are terminated (process group, SIGTERM then SIGKILL) when the block ends, also on
  Ctrl+C and SIGTERM (clients/cli.py turns SIGTERM into KeyboardInterrupt), and they get SIGTERM
  from the kernel if the launcher itself is killed (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import _thread
import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

from core.errors import AdlMotionError, InvalidInput


TAIL_LINES = 12


class ChildExited(AdlMotionError):
    code = "child_exited"


def tcp_host_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp/HOST:PORT`` zenoh endpoint, None for other protocols."""
    if not endpoint.startswith("tcp/"):
        return None
    host, _, port = endpoint[4:].split("#")[0].rpartition(":")
    return host.strip("[]"), int(port)


def port_free(host: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family) as s:
        # as the servers themselves bind: a port left in TIME_WAIT by a process that just died is free,
        # one that something listens on is not
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def require_free(host: str, port: int, what: str, flag: str) -> None:
    """InvalidInput ``port_in_use`` unless ``host:port`` can be bound."""
    if not port_free(host, port):
        raise InvalidInput(f"{what} {host}:{port} is already in use (another adl-motion serve or ui?)", code="port_in_use",
                           host=host, port=port, fix=f"stop the program that holds it, or choose another with {flag}")


def die_with_parent() -> None:
    """In a child before exec (``preexec_fn``): the kernel sends it SIGTERM when its parent dies."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class Child:
    def __init__(self, name: str, argv: list[str], log: Path):
        self.name, self.log = name, Path(log)
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "clients.cli", *argv], stdout=self._fh, stderr=subprocess.STDOUT,
                                     start_new_session=True, preexec_fn=die_with_parent,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))

    def tail(self, n: int = TAIL_LINES) -> list[str]:
        try:
            lines = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return []
        return [ln for ln in lines if ln.strip()][-n:]

    def terminate(self, timeout: float = 10.0) -> None:
        p = self.proc
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(p.pid, signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        with contextlib.suppress(ProcessLookupError, PermissionError):  # the service's workers too
            os.killpg(p.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(2)
        self._fh.close()


class Children:
    """``with Children() as kids: kids.start(name, argv, log)``; see the module docstring."""

    def __init__(self, stream=None, poll_s: float = 0.2):
        self.kids: list[Child] = []
        self.dead: Child | None = None
        self._stream = stream or sys.stderr
        self._poll_s = poll_s
        self._done = threading.Event()
        self._watcher = threading.Thread(target=self._watch, name="launcher-watch", daemon=True)

    def start(self, name: str, argv: list[str], log: Path) -> Child:
        c = Child(name, argv, log)
        self.kids.append(c)
        if not self._watcher.is_alive():
            self._watcher.start()
        return c

    def _watch(self) -> None:
        while not self._done.wait(self._poll_s):
            for c in list(self.kids):
                if c.proc.poll() is not None and not self._done.is_set():
                    self.dead = c
                    lines = [f"{c.name} exited with code {c.proc.returncode}; its last lines ({c.log}):"]
                    self._stream.write("\n".join(lines + [f"  | {ln}" for ln in c.tail()]) + "\n")
                    self._stream.flush()
                    _thread.interrupt_main()
                    return

    def error(self) -> ChildExited:
        c = self.dead
        return ChildExited(f"{c.name} exited with code {c.proc.returncode} (its last lines are above; full log {c.log})",
                           child=c.name, exit_code=c.proc.returncode, log=str(c.log),
                           fix=f"read {c.log}; a port in use or a missing dependency are the usual causes")

    def __enter__(self) -> "Children":
        return self

    def __exit__(self, exc_type, exc, tb):
        self._done.set()
        for c in reversed(self.kids):
            c.terminate()
        if self.dead is not None and (exc_type is None or issubclass(exc_type, KeyboardInterrupt)):
            raise self.error() from None
        return False
