"""Fault-injection tools for the reliability tests: a loopback TCP proxy we can cut, log readers."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

from clients.launcher import die_with_parent


class CuttableProxy:
    """Forwards 127.0.0.1:<listen_port> to 127.0.0.1:<target_port> through ``link_proc``, a process of its
    own; ``cut()`` drops every connection and refuses new ones (a network interruption), ``restore()``
    forwards again, ``longest_stall_s`` is the link's own measured lateness (retry evidence: the
    Recorder's ``links``)."""

    def __init__(self, listen_port: int, target_port: int):
        self.listen_port, self.target_port = listen_port, target_port
        self._proc = subprocess.Popen([sys.executable, "-m", "tests.reliability.link_proc", str(listen_port),
                                       str(target_port)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                      preexec_fn=die_with_parent)
        self._lock = threading.Lock()
        self._ask("ready")

    def _ask(self, *words) -> dict:
        with self._lock:
            self._proc.stdin.write(" ".join(map(str, words)) + "\n")
            self._proc.stdin.flush()
            line = self._proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the link process ended (rc {self._proc.poll()})")
        return json.loads(line)

    def cut(self) -> float:
        """Drop every forwarded connection now; returns the time of the cut (monotonic)."""
        return self._ask("cut")["t"]

    def restore(self) -> None:
        self._ask("restore")

    @property
    def pid(self) -> int:
        return self._proc.pid

    @property
    def accepted(self) -> int:
        return self._ask("accepted")["accepted"]

    def longest_stall_s(self, t_from: float, t_to: float) -> float:
        """The longest time the link's loop was not running, among stalls overlapping [t_from, t_to]."""
        return self._ask("stalls", t_from, t_to)["longest_s"]

    def close(self) -> None:
        if self._proc.poll() is None:
            self._proc.stdin.close()
            try:
                self._proc.wait(2)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(2)
        self._proc.stdout.close()


def json_lines(path: Path) -> list[dict]:
    out = []
    for line in Path(path).read_text(errors="replace").splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
    return out


def arm_events(path: Path, event: str) -> list[dict]:
    return [d for d in json_lines(path) if d.get("event") == event]
