"""A zenoh router from the eclipse-zenoh Python package: ``adl-motion router`` (docs/FEASIBILITY.md).

The same role as ``zenohd`` for machines where only this project is installed: service instances
on several machines connect to it as peers (``adl-motion serve --config peer-to-router.json5``) and
clients (the UI, ``adl-motion plan --service``) connect to it (examples/zenoh/client-to-router.json5).

    adl-motion router --listen tcp/0.0.0.0:7447        # or: python -m clients.zenoh_router ...

Defaults: multicast scouting off (peers name the router explicitly), the project's 1 s link lease
(a dead peer's liveliness tokens -- and so a killed instance -- disappear within about a second),
no storage, no REST plugin. ``--config FILE.json5`` replaces all of this with any zenoh router
configuration (TLS, access control); ``--listen`` still overrides its endpoints. Runs until
SIGINT / SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from core.errors import AdlMotionError, InvalidInput
from service.config import DEFAULT_ENDPOINT

DEFAULT_LISTEN = DEFAULT_ENDPOINT  # a loopback router replaces the service's embedded peer


def router_config(config_file: str | None = None, listen: list[str] | None = None):
    import zenoh

    from service.config import KEEP_ALIVE, LEASE_MS

    if config_file:
        try:
            c = zenoh.Config.from_file(str(config_file))
        except Exception as e:  # noqa: BLE001 - zenoh's error names the problem in the file
            raise InvalidInput(f"cannot read the zenoh config {config_file!r} ({str(e).splitlines()[0][:300]}); "
                               "give a valid json5 zenoh configuration", code="invalid_arguments", field="config") from None
    else:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
        c.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
        listen = listen or [DEFAULT_LISTEN]
    c.insert_json5("mode", json.dumps("router"))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return c


def open_router(config_file: str | None = None, listen: list[str] | None = None):
    """Open the router session (closing it stops the router)."""
    import zenoh

    try:
        return zenoh.open(router_config(config_file, listen))
    except zenoh.ZError as e:
        raise AdlMotionError(f"cannot start the zenoh router on {listen or 'the config endpoints'} "
                             f"({str(e).splitlines()[0][:300]}); is the port in use? pass another --listen",
                             code="zenoh_open_failed", field="listen") from None


def run_router(config_file: str | None = None, listen: list[str] | None = None,
               stop_event: threading.Event | None = None) -> int:
    stop_event = stop_event or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop_event.set())
    session = open_router(config_file, listen)
    sys.stderr.write(json.dumps({"event": "router", "zid": str(session.info.zid()), "listen": listen or "config"}) + "\n")
    sys.stderr.flush()
    try:
        while not stop_event.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def _router(args) -> dict | None:
    run_router(args.config, args.listen)
    return None


def register(sub, common) -> None:
    from .cli import command

    p = command(sub, common, "router", "Run a zenoh router (like zenohd) that service instances and batch clients "
                "connect to across machines (docs/FEASIBILITY.md).", _router)
    p.add_argument("--listen", metavar="ENDPOINT", action="append",
                   help=f"listen endpoint, repeatable (default {DEFAULT_LISTEN}; tcp/0.0.0.0:7447 for other machines)")
    p.add_argument("--config", metavar="FILE.json5", help="any zenoh router config file (TLS, access control)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m clients.zenoh_router", description=__doc__.splitlines()[0])
    ap.add_argument("--listen", action="append", metavar="ENDPOINT")
    ap.add_argument("--config", metavar="FILE.json5")
    a = ap.parse_args(argv)
    try:
        return run_router(a.config, a.listen)
    except AdlMotionError as e:
        sys.stdout.write(json.dumps(e.to_dict()) + "\n")
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
