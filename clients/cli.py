"""The ``adl-motion`` command line (argparse + rich).

Every command is a function that takes the parsed arguments and returns the reply document (the
same dict the Python API and the zenoh service return). ``--json`` prints exactly that document;
otherwise ``render`` shows it for a person. Any user mistake becomes a structured error on stdout
and exit code 2 -- never a traceback.

Commands live in small modules (clients/commands_*.py), each with a ``register(sub, common)``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any, Callable

from planner.errors import AdlMotionError, InvalidInput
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
        raise InvalidInput(f"{message}; run `{self.prog} --help` for usage", code="invalid_arguments")


def angles(values, deg: bool) -> list[float] | None:
    """Angle arguments in radians (``--deg``: given in degrees); None stays None."""
    import math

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


def _render_default(doc: dict, console) -> None:
    from rich.pretty import Pretty

    console.print(Pretty(doc))


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    want_json = "--json" in argv
    debug = "--debug" in argv
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "_handler", None):
            parser.print_help()
            return 0 if not argv else 2
        doc = args._handler(args)
    except AdlMotionError as e:
        return _fail(e.to_dict(), want_json, 2)
    except KeyboardInterrupt:
        return _fail({"ok": False, "error": {"code": "interrupted", "message": "interrupted by the user"}}, want_json, 130)
    except Exception as e:  # an internal fault: still structured, traceback only on --debug
        if debug or os.environ.get("ADL_MOTION_DEBUG"):
            raise
        msg = f"internal error {type(e).__name__}: {e}; rerun with --debug and report it"
        return _fail({"ok": False, "error": {"code": "internal_error", "message": msg}}, want_json, 1)
    if doc is None:
        return 0
    if want_json:
        emit_json(doc)
    else:
        from rich.console import Console

        (args._render or _render_default)(doc, Console())
    return 0 if doc.get("ok", True) else 2


def _fail(doc: dict, want_json: bool, code: int) -> int:
    if want_json:
        emit_json(doc)
    else:
        from rich.console import Console
        from rich.markup import escape

        err = doc["error"]
        Console(stderr=True, soft_wrap=True).print(f"[bold red]error[/] {escape('[' + err['code'] + ']')} {escape(err['message'])}")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
