"""Fault-injection tools for the reliability tests: a loopback TCP proxy we can cut, log readers."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path


class CuttableProxy:
    """Forwards 127.0.0.1:<listen_port> to 127.0.0.1:<target_port>; ``cut()`` drops every connection and
    refuses new ones (a network interruption), ``restore()`` forwards again."""

    def __init__(self, listen_port: int, target_port: int):
        self.listen_port, self.target_port = listen_port, target_port
        self._srv = socket.socket()
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind(("127.0.0.1", listen_port))
        self._srv.listen(16)
        self._srv.settimeout(0.1)
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self._open = True
        self._closed = False
        self.accepted = 0
        self._t = threading.Thread(target=self._accept, daemon=True)
        self._t.start()

    def _accept(self) -> None:
        while not self._closed:
            try:
                c, _ = self._srv.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            if not self._open:
                c.close()
                continue
            try:
                up = socket.create_connection(("127.0.0.1", self.target_port), timeout=1.0)
            except OSError:
                c.close()
                continue
            for s in (c, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(None)
            with self._lock:
                self._conns += [c, up]
                self.accepted += 1
            threading.Thread(target=self._pipe, args=(c, up), daemon=True).start()
            threading.Thread(target=self._pipe, args=(up, c), daemon=True).start()

    @staticmethod
    def _pipe(a: socket.socket, b: socket.socket) -> None:
        try:
            while True:
                data = a.recv(65536)
                if not data:
                    break
                b.sendall(data)
        except OSError:
            pass
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self) -> float:
        """Drop every forwarded connection now; returns the time of the cut (monotonic)."""
        self._open = False
        t = time.monotonic()
        with self._lock:
            conns, self._conns = self._conns, []
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        return t

    def restore(self) -> None:
        self._open = True

    def close(self) -> None:
        self._closed = True
        self.cut()
        self._srv.close()
        self._t.join(1.0)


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
