"""CLI: ``ui`` -- the assistive web page (docs/UI.md)."""

from __future__ import annotations

import argparse

from clients.cli import command
from core.errors import InvalidInput


def _ui(args: argparse.Namespace) -> dict | None:
    from clients.ui.app import run_ui

    if not (0 < args.port < 65536):
        raise InvalidInput("--port must be 1..65535", code="invalid_arguments")
    if args.heartbeat_s <= 0:
        raise InvalidInput("--heartbeat-s must be > 0", code="invalid_arguments")
    return run_ui(port=args.port, host=args.host, connect=args.connect, arm=args.arm, heartbeat_s=args.heartbeat_s,
                  seed=args.seed, with_sim=args.with_sim, allow_hosts=tuple(args.allow_host or ()))


def register(sub, common) -> None:
    p = command(sub, common, "ui", "Serve the assistive web page on http://127.0.0.1:8765/?token=... (docs/UI.md).", _ui)
    p.add_argument("--port", type=int, default=8765, help="HTTP port (default 8765)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1, this machine only)")
    p.add_argument("--allow-host", action="append", metavar="NAME",
                   help="also accept requests for this Host name (repeatable; loopback and --host always are)")
    p.add_argument("--connect", metavar="ENDPOINT", help="the service's zenoh endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--arm", default="xarm6", help="key prefix adl/<arm> (default xarm6)")
    p.add_argument("--heartbeat-s", type=float, default=2.0,
                   help="stop the arm if the page sends no heartbeat for this long while it moves (default 2 s)")
    p.add_argument("--seed", type=int, default=1, help="planning seed (default 1)")
    p.add_argument("--with-sim", action="store_true",
                   help="also start the service and the simulated arm (child processes) on the endpoint")
