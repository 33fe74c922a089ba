"""The ``adl-motion`` command line (argparse + rich).

Every command is a function that takes the parsed arguments and returns the reply document (the
same dict the Python API and the zenoh service return). ``--json`` prints exactly that document;
otherwise ``render`` shows it for a person (rich tables, mm and deg, at most 80 columns). Any user
mistake, an unreachable service included, exits with code 2 and one format on stderr --
``error: <code>: <message>`` then ``fix: <what to do>`` -- plus the structured error on stdout with
``--json``; never a traceback.

Commands live in small modules (clients/commands_*.py), each with a ``register(sub, common)``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
from contextlib import contextmanager
from typing import Any, Callable

from core.errors import AdlMotionError, InvalidInput, error_dict
from planner.wire import jsonable

Handler = Callable[[argparse.Namespace], dict]
Renderer = Callable[[dict, Any], None]

COMMAND_MODULES = (
    "clients.commands_model",
    "clients.commands_scene",
    "clients.commands_plan",
    "clients.commands_service",
    "clients.commands_analysis",
    "clients.demo",
    "clients.commands_ui",
    "clients.zenoh_router",
)


class _Parser(argparse.ArgumentParser):
    """argparse that raises a structured error instead of printing usage and exiting."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise InvalidInput(message, code="invalid_arguments", fix=f"run `{self.prog} --help` for the flags")


def angles(values, deg: bool) -> list[float] | None:
    """Angle arguments in radians (``--deg``: given in degrees); None stays None."""
    return None if values is None else ([math.radians(v) for v in values] if deg else list(values))


def command(sub, common, name: str, help: str, handler: Handler, render: Renderer | None = None) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=help, parents=[common])
    p.set_defaults(_handler=handler, _render=render)
    return p


def build_parser() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    common.add_argument("--json", action="store_true", help="print exactly one JSON object")
    common.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    parser = _Parser(prog="adl-motion", description="Motion planning for a wheelchair-mounted xArm6 (ADL assistance).")
    sub = parser.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")
    import importlib

    for mod in COMMAND_MODULES:
        try:
            module = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name == mod:  # a command group not built yet
                continue
            raise
        module.register(sub, common)
    return parser


def emit_json(doc: dict, stream=None) -> None:
    (stream or sys.stdout).write(json.dumps(jsonable(doc), allow_nan=False) + "\n")


# -- output for people -------------------------------------------------------------------------

WIDTH = 80  # every plain table and line fits a classic terminal


def esc(text: str) -> str:
    """Text shown literally by rich (a column header "time [s]" is not a style tag)."""
    from rich.markup import escape

    return escape(text)


def console(stderr: bool = False):
    """The console for people: at most ``WIDTH`` columns wide, even on a wider terminal."""
    from rich.console import Console

    c = Console(stderr=stderr)
    if c.width > WIDTH:
        c.width = WIDTH
    return c


def num(v, digits: int = 3) -> str:
    """A number as a person reads it: ``digits`` significant digits, no ``3.64e-17`` for zero."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if not math.isfinite(v):
        return str(v)
    if abs(v) < 5e-4:  # rounding noise such as 3.64e-17 for a zero; a person reads fixed point
        return "0"
    return f"{v:.{digits}g}" if abs(v) < 10 ** digits else f"{v:.0f}"


def fixed(v: float, decimals: int = 1) -> str:
    """A number with ``decimals`` decimals, as in a table of mm or degrees; never ``-0.0`` for a rounding
    noise such as -1.7e-16 (rounded first, then the sign of zero dropped)."""
    return f"{round(float(v), decimals) + 0.0:.{decimals}f}"


def _cell(v) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k} {_cell(x)}" for k, x in v.items())
    if isinstance(v, (list, tuple)):
        return ", ".join(_cell(x) for x in v)
    return "-" if v is None else num(v)


def render_fields(doc: dict, console, title: str | None = None) -> None:
    """Any reply document as a two-column table (field, value): the fallback for a command
    without its own renderer, so that no Python repr ever reaches a person."""
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=title, show_header=False, box=None, padding=(0, 1))
    t.add_column(style="bold", no_wrap=True)
    t.add_column(overflow="fold")
    for k, v in doc.items():
        if k == "ok":
            continue
        t.add_row(escape(k.replace("_", " ")), escape(_cell(v)))
    console.print(t)


def render_written(doc: dict, console) -> None:
    """A command that wrote a file: say which, then the rest of its reply."""
    from rich.markup import escape

    console.print(f"[bold green]wrote[/] {escape(str(doc['path']))}")
    rest = {k: v for k, v in doc.items() if k not in ("path", "ok")}
    if rest:
        render_fields(rest, console)


# -- errors ------------------------------------------------------------------------------------

# What to do about each error code, when the error itself does not say (its detail's "fix").
FIXES = {
    "invalid_arguments": "run `adl-motion COMMAND --help` for the flags",
    "invalid_input": "check the values against `adl-motion COMMAND --help` (angles in rad, add --deg; lengths in m, add --mm)",
    "invalid_endpoint": "write a zenoh endpoint as PROTOCOL/HOST:PORT, e.g. tcp/127.0.0.1:7447",
    "joint_limits": "give joint values inside the limits of `adl-motion model`",
    "unreachable": "choose a position within the arm's reach (about 0.7 m from the base)",
    "orientation_unreachable": "choose another orientation (--rpy) for this position",
    "service_unavailable": "start the service with `adl-motion serve`, or point the flag at a running one",
    "timeout": "retry, or give the service more time",
    "port_in_use": "stop the program that holds the port, or choose another port",
    "child_exited": "read the log lines above; rerun with --debug for more",
    "interrupted": "rerun the command",
    "internal_error": "rerun with --debug and report the traceback",
}

# The flag that names a service endpoint, per command (for service_unavailable).
ENDPOINT_FLAGS = ("service", "connect", "router", "listen")


def check_endpoint(value: str, flag: str) -> str:
    """A zenoh endpoint ``tcp/HOST:PORT`` (also udp, tls, quic, ws; unixsock-stream/PATH), or InvalidInput."""
    m = re.fullmatch(r"(tcp|udp|tls|quic|ws)/(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})(#.*)?", value or "")
    ok = (m is not None and 0 < int(m.group(3)) < 65536) or re.fullmatch(r"unixsock-stream/.+", value or "") is not None
    if not ok:
        raise InvalidInput(f"--{flag} {value!r} is not a zenoh endpoint", code="invalid_endpoint", field=flag,
                           fix=f"write --{flag} PROTOCOL/HOST:PORT, e.g. --{flag} tcp/127.0.0.1:7447")
    return value


def _check_endpoints(args: argparse.Namespace) -> None:
    for flag in ENDPOINT_FLAGS:
        v = getattr(args, flag, None)
        for e in (v if isinstance(v, list) else [v] if isinstance(v, str) else []):
            check_endpoint(e, flag.replace("_", "-"))


def unit_hint(args: argparse.Namespace | None) -> str | None:
    """'did you mean --deg/--mm?' when angles given in rad exceed 2π, or lengths given in m exceed 2 m."""
    if args is None:
        return None
    for name in ("joints", "goal_joints", "start_joints", "seed", "rpy", "goal_rpy"):
        v = getattr(args, name, None)
        if isinstance(v, list) and not getattr(args, "deg", False) and any(abs(x) > 2 * math.pi for x in v):
            return f"--{name.replace('_', '-')} has values above 2π rad: if they are degrees, add --deg"
    for name in ("position", "goal_position"):
        v = getattr(args, name, None)
        if isinstance(v, list) and not getattr(args, "mm", False) and any(abs(x) > 2.0 for x in v):
            return f"--{name.replace('_', '-')} has values above 2 m: if they are millimetres, add --mm"
    return None


def _service_flag(args: argparse.Namespace | None) -> tuple[str, str]:
    """(endpoint, flag) of the service a command tried to reach."""
    from service.config import DEFAULT_ENDPOINT

    for flag in ENDPOINT_FLAGS:
        v = getattr(args, flag, None) if args is not None else None
        if flag in vars(args or argparse.Namespace()):
            ep = v[0] if isinstance(v, list) and v else v
            return ep or DEFAULT_ENDPOINT, "--" + flag
    return DEFAULT_ENDPOINT, "--connect"


def service_unavailable(args: argparse.Namespace | None) -> dict:
    ep, flag = _service_flag(args)
    return error_dict("service_unavailable", f"no adl-motion service answers at {ep}", endpoint=ep, flag=flag,
                      fix=f"start it with `adl-motion serve --listen {ep}`, or pass {flag} ENDPOINT of a running one")


def main(argv: list[str] | None = None) -> int:
    from .client import ServiceUnavailable

    argv = list(sys.argv[1:] if argv is None else argv)
    want_json = "--json" in argv
    debug = "--debug" in argv
    args = None
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "_handler", None):
            parser.print_help()
            return 0 if not argv else 2
        _check_endpoints(args)
        with _signals_as_exit():
            doc = args._handler(args)
    except ServiceUnavailable:
        return _fail(service_unavailable(args), want_json, 2)
    except AdlMotionError as e:  # a ServiceError too: the service's structured error, a user's mistake or an infeasible goal
        return _fail(e.to_dict(), want_json, 2, unit_hint(args))
    except KeyboardInterrupt as e:
        why = "terminated (SIGTERM)" if isinstance(e, _Exit) else "interrupted by the user"
        return _fail(error_dict("interrupted", why), want_json, 143 if isinstance(e, _Exit) else 130)
    except Exception as e:  # an internal fault: still structured, traceback only on --debug
        if debug or os.environ.get("ADL_MOTION_DEBUG"):
            raise
        return _fail(error_dict("internal_error", f"{type(e).__name__}: {e}"), want_json, 1)
    if doc is None:
        return 0
    if not doc.get("ok", True) and "error" in doc:  # an infeasible plan and the like: the one error format
        return _fail(doc, want_json, 2, unit_hint(args))
    if want_json:
        emit_json(doc)
        return 0 if doc.get("ok", True) else 2
    (args._render or render_fields)(doc, console())
    return 0 if doc.get("ok", True) else 2


class _Exit(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl+C: ``finally`` blocks run, so a launcher's children are terminated."""


@contextmanager
def _signals_as_exit():
    def on_term(signum, frame):
        raise _Exit()

    try:
        old = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread (a test): nothing to install
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def format_error(err: dict, hint: str | None = None) -> list[str]:
    """The one plain error format: ``error: <code>: <message>`` and a ``fix:`` line."""
    detail = err.get("detail") or {}
    fix = detail.get("fix") if isinstance(detail, dict) else None
    lines = [f"error: {err['code']}: {err['message']}"]
    if hint:
        lines.append(f"hint: {hint}")
    lines.append(f"fix: {fix or FIXES.get(err['code'], 'see `adl-motion COMMAND --help`')}")
    return lines


def _fail(doc: dict, want_json: bool, code: int, hint: str | None = None) -> int:
    if hint and want_json:
        doc = {**doc, "error": {**doc["error"], "hint": hint}}
    if want_json:
        emit_json(doc)
    for line in format_error(doc["error"], hint):
        sys.stderr.write(line + "\n")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
