"""Structured errors: every failure a user or client can cause carries a code and a fix.

The wire form (docs/API.md) is ``{"ok": false, "error": {"code", "message", ...}}``.
"""

from __future__ import annotations

from typing import Any


class AdlMotionError(Exception):
    """Base of every error the product reports to a user; ``code`` is snake_case and stable."""

    code = "error"

    def __init__(self, message: str, code: str | None = None, **detail: Any):
        super().__init__(message)
        if code is not None:
            self.code = code
        self.message = message
        self.detail = detail

    def to_dict(self) -> dict[str, Any]:
        err: dict[str, Any] = {"code": self.code, "message": self.message}
        if self.detail:
            err["detail"] = self.detail
        return {"ok": False, "error": err}


class InvalidInput(AdlMotionError):
    """A request, argument or file that does not follow the contract."""

    code = "invalid_input"


class SceneError(InvalidInput):
    code = "invalid_scene"


class Infeasible(AdlMotionError):
    """A well-formed request that cannot be served; ``code`` is a reason code (docs/PROTOCOL.md, "Errors")."""

    code = "infeasible"


def error_dict(code: str, message: str, **detail: Any) -> dict[str, Any]:
    return AdlMotionError(message, code=code, **detail).to_dict()
