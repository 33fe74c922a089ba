"""Query plumbing shared by the service's two processes (server and streamer): guarded handlers,
one structured reply per query, one JSON log line per request on stderr.

A handler may raise ``AdlMotionError`` (it becomes the structured reply) or anything else (an
``internal_error`` reply naming the request id); nothing a request contains escapes a handler.
"""

from __future__ import annotations

import json
import logging
import sys
import time
import uuid
from typing import Any, Callable

import zenoh

from core.errors import AdlMotionError


log = logging.getLogger("adl_motion.service")


def dumps(doc: dict) -> str:
    return json.dumps(doc, allow_nan=False, separators=(",", ":"))


def log_line(doc: dict) -> None:
    log.info(dumps({"ts": round(time.time(), 3), **doc}))


def configure_logging() -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    root = logging.getLogger("adl_motion")
    root.handlers[:] = [handler]
    root.setLevel(logging.INFO)
    root.propagate = False


def payload(query: zenoh.Query) -> bytes | None:
    return None if query.payload is None else query.payload.to_bytes()


def reply(query: zenoh.Query, rid: str, key: str, doc: dict | bytes, t0: float, **log_extra) -> None:
    """Answer once (the concrete key asked for, or ``key`` for a wildcard query), drop, log."""
    try:
        qkey = str(query.key_expr)
    except Exception:  # noqa: BLE001 - already answered and dropped
        return
    reply_key = qkey if "*" not in qkey else key
    try:
        if isinstance(doc, bytes):
            query.reply(reply_key, doc)
            outcome = "ok"
        else:
            doc = {**doc, "request_id": rid}
            query.reply(reply_key, dumps(doc))
            outcome = "ok" if doc.get("ok", True) else doc["error"]["code"]
    except Exception as e:  # noqa: BLE001 - e.g. the querier timed out and left
        outcome = f"reply_failed:{type(e).__name__}"
    finally:
        try:
            query.drop()
        except Exception:  # noqa: BLE001
            pass
    log_line({"request_id": rid, "key": qkey, "outcome": outcome,
              "ms": round((time.perf_counter() - t0) * 1e3, 3), **log_extra})


def answer(query: zenoh.Query, rid: str, key: str, handler: Callable[[zenoh.Query, str], Any]) -> None:
    """Run ``handler(query, rid)``; whatever it raises becomes the structured reply."""
    t0 = time.perf_counter()
    try:
        handler(query, rid)
    except AdlMotionError as e:
        reply(query, rid, key, e.to_dict(), t0)
    except Exception as e:  # noqa: BLE001 - a request never takes the service down
        log.exception("handler %s failed", key)
        reply(query, rid, key, {"ok": False, "error": {
            "code": "internal_error", "message": f"{type(e).__name__}: {e}; report it with request_id {rid}"}}, t0)


def guarded(key: str, handler: Callable[[zenoh.Query, str], Any], on_request: Callable[[], None] | None = None):
    """A zenoh query callback running ``handler(query, request_id)`` that always replies."""
    def on_query(query: zenoh.Query) -> None:
        rid = uuid.uuid4().hex[:10]
        if on_request is not None:
            on_request()
        answer(query, rid, key, handler)
    return on_query


__all__ = ["answer", "configure_logging", "dumps", "guarded", "log_line", "payload", "reply"]
