"""`adl-motion ui --with-sim` (and `serve`) as a launcher: a taken port is a clear error before
anything starts, a child that dies is reported with its last lines and a non-zero exit, and SIGTERM
leaves no child (nor grandchild: the service's workers) running. Real processes on loopback."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from harness.procs import ROOT, free_port, wait_for

ERROR = re.compile(r"^error: ([a-z_]+): (.+)$", re.M)


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), RUST_LOG="error")


def cli(*argv, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "clients.cli", *argv], cwd=ROOT, env=_env(), capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture
def taken_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    yield s.getsockname()[1]
    s.close()


@pytest.mark.parametrize("argv, flag", [
    (["serve", "--listen", "tcp/127.0.0.1:{p}"], "--listen"),
    (["ui", "--with-sim", "--port", "{free}", "--connect", "tcp/127.0.0.1:{p}"], "--connect"),
    (["ui", "--port", "{p}"], "--port"),
])
def test_a_taken_port_is_a_clear_error_before_anything_starts(taken_port, argv, flag):
    argv = [a.format(p=taken_port, free=free_port()) for a in argv]
    r = cli(*argv)
    assert r.returncode == 2, r.stderr
    m = ERROR.search(r.stderr)
    assert m and m.group(1) == "port_in_use", r.stderr
    assert str(taken_port) in m.group(2) and flag in r.stderr
    assert "Traceback" not in r.stderr and "open http" not in r.stdout


def descendants(pid: int) -> set[int]:
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for f in Path(f"/proc/{p}/task").glob("*/children"):
            try:
                kids = {int(x) for x in f.read_text().split()}
            except OSError:
                continue
            todo += list(kids - out)
            out |= kids
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


class UI:
    def __init__(self, tmp: Path):
        self.ep = f"tcp/127.0.0.1:{free_port()}"
        self.log = tmp / "ui.log"
        self.fh = open(self.log, "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "clients.cli", "ui", "--with-sim", "--port", str(free_port()),
                                      "--connect", self.ep], cwd=ROOT, env=_env(), stdout=self.fh, stderr=subprocess.STDOUT)

    def children(self, n: int = 2) -> list[int]:
        return wait_for(lambda: (k := sorted(descendants(self.proc.pid))) and len(k) >= n and k, 60, "the ui's children")

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.fh.close()


@pytest.fixture
def ui(tmp_path):
    u = UI(tmp_path)
    yield u
    for pid in descendants(u.proc.pid):  # only if a test failed: never leave our own processes behind
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    u.close()


def test_sigterm_to_the_ui_leaves_no_child_running(ui):
    wait_for(lambda: "open http" in ui.text(), 60, "the ui's URL")
    ui.children(2)
    time.sleep(3.0)  # the service has started its planning workers by now
    family = descendants(ui.proc.pid)
    assert len(family) >= 2
    ui.proc.send_signal(signal.SIGTERM)
    code = ui.proc.wait(60)
    assert code != 0
    # the ui waits for its children before it exits: nothing of the family may be left by now
    left = [p for p in family if alive(p)]
    assert not left, f"still running after SIGTERM to the ui: {left}"


def test_a_child_that_dies_is_reported_and_the_ui_exits_non_zero(ui):
    wait_for(lambda: "open http" in ui.text(), 60, "the ui's URL")
    kids = ui.children(2)
    # the service is the first child: kill it as a crash would
    service = next(p for p in kids if b"serve" in Path(f"/proc/{p}/cmdline").read_bytes())
    family = descendants(ui.proc.pid)
    os.kill(service, signal.SIGKILL)
    code = ui.proc.wait(60)
    text = ui.text()
    assert code == 2, text
    assert re.search(r"the service \(adl-motion serve\) exited with code -9", text), text
    m = ERROR.search(text)
    assert m and m.group(1) == "child_exited", text
    assert re.search(r"^fix: ", text, re.M)
    left = [p for p in family if alive(p)]
    assert not left, f"still running after the ui exited: {left}"
