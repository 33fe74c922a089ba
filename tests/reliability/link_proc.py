"""A loopback TCP link we can cut, as a process of its own (``helpers.CuttableProxy`` drives it).

    python -m tests.reliability.link_proc LISTEN_PORT TARGET_PORT

Forwards 127.0.0.1:LISTEN_PORT to 127.0.0.1:TARGET_PORT in one select loop. Its own process, so no
thread of the test (the recorder's JSON decoding, the client's polling) holds it back from the GIL,
and real-time when it may be (like the arm it carries), so it stands for a link, not for a busy
Python process. It measures its own lateness: a wake of the loop more than ``LATE_S`` after the
last one is a stall of this machine, kept as (end, length) for the tests' retry evidence.

Commands, one per line on stdin, each answered by one JSON line on stdout:
``ready`` -> {"port"}; ``cut`` -> {"t"} (every connection dropped, new ones refused);
``restore`` -> {}; ``accepted`` -> {"accepted"} (connections forwarded so far); ``stalls T_FROM
T_TO`` -> {"longest_s"} (monotonic clock, which is the same in every process). End of stdin (the test ended or died) closes everything.
"""

from __future__ import annotations

import json
import os
import selectors
import socket
import sys
import time

from service.config import realtime_thread

WAKE_S = 0.002  # the loop wakes at least this often, so its lateness is measured while idle too
LATE_S = 0.005  # a wake later than this after the last one is kept as a stall


class Link:
    def __init__(self, listen_port: int, target_port: int):
        self.target_port = target_port
        self.sel = selectors.DefaultSelector()
        self.srv = socket.socket()
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", listen_port))
        self.srv.listen(16)
        self.srv.setblocking(False)
        self.sel.register(self.srv, selectors.EVENT_READ, "accept")
        self.sel.register(sys.stdin, selectors.EVENT_READ, "command")
        self.peer: dict[socket.socket, socket.socket] = {}
        self.open, self.running, self.accepted = True, True, 0
        self.stalls: list[tuple[float, float]] = []  # (the wake that ended it, its length s)

    def _accept(self) -> None:
        try:
            c, _ = self.srv.accept()
        except BlockingIOError:
            return
        if not self.open:
            c.close()
            return
        try:
            up = socket.create_connection(("127.0.0.1", self.target_port), timeout=1.0)
        except OSError:
            c.close()
            return
        for s in (c, up):
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.setblocking(True)  # sendall on loopback: the peer's buffer, never a long wait
            self.sel.register(s, selectors.EVENT_READ, "data")
        self.peer[c], self.peer[up] = up, c
        self.accepted += 1

    def _drop(self, s: socket.socket) -> None:
        for x in (s, self.peer.pop(s, None)):
            if x is None:
                continue
            self.peer.pop(x, None)
            try:
                self.sel.unregister(x)
            except (KeyError, ValueError):
                pass
            try:
                x.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            x.close()

    def _forward(self, s: socket.socket) -> None:
        try:
            data = s.recv(65536)
            if data:
                self.peer[s].sendall(data)
                return
        except (OSError, KeyError):
            pass
        self._drop(s)

    def _command(self) -> None:
        line = sys.stdin.readline()
        if not line:
            self.running = False
            return
        cmd, *args = line.split()
        out: dict = {}
        if cmd == "ready":
            out = {"port": self.srv.getsockname()[1]}
        elif cmd == "cut":
            self.open = False
            out = {"t": time.monotonic()}
            for s in list(self.peer):
                self._drop(s)
        elif cmd == "restore":
            self.open = True
        elif cmd == "stalls":
            t_from, t_to = float(args[0]), float(args[1])
            overlapping = [g for end, g in self.stalls if end >= t_from and end - g <= t_to]
            out = {"longest_s": max(overlapping, default=0.0)}
        elif cmd == "accepted":
            out = {"accepted": self.accepted}
        sys.stdout.write(json.dumps(out) + "\n")
        sys.stdout.flush()

    def run(self) -> None:
        last = time.monotonic()
        while self.running:
            events = self.sel.select(WAKE_S)
            now = time.monotonic()
            if now - last > LATE_S:
                self.stalls.append((now, now - last))
                del self.stalls[:-10_000]
            last = now
            for key, _ in events:
                if key.data == "accept":
                    self._accept()
                elif key.data == "command":
                    self._command()
                else:
                    self._forward(key.fileobj)
        for s in list(self.peer):
            self._drop(s)
        self.srv.close()


def main() -> None:
    realtime_thread()  # best effort, as the sim arm's loops: a link, not a busy process
    Link(int(sys.argv[1]), int(sys.argv[2])).run()
    os._exit(0)


if __name__ == "__main__":
    main()
