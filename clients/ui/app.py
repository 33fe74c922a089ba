"""``adl-motion ui``: the assistive web page's ASGI app (starlette), a zenoh client of the service.

The page never talks to zenoh. It talks to this app:

- ``GET /ws`` (websocket): the app pushes the whole screen state on every change; the page sends a
  heartbeat every 0.5 s and may send ``{"type": "stop"}``.
- ``POST /api/stop``: STOP. Served by its own thread pool straight to the service's ``stop``
  queryable; it never waits behind a plan request (plans run in another pool, and the service
  answers ``stop`` outside its planning workers).
- ``POST /api/select`` ``{"adl": id | "rest"}``, ``POST /api/execute`` ``{"plan_id"}``,
  ``POST /api/back``, ``POST /api/clear_fault`` (the arm's latched fault, once it is at rest),
  ``GET /api/preview/<plan_id>``, ``GET /api/state``.

Safety: while the arm moves, the app watches the page. If no page is connected, or no heartbeat
arrived for ``heartbeat_s`` (the user lost their STOP button), it sends ``stop`` to the service. If
the arm disappears it sends ``stop`` too (the service also aborts on its own heartbeat). If the
service disappears, the page says so; the arm's own watchdog stops it when setpoints stop coming.

State is kept here, not in the page, so every open page shows the same thing and a reload resumes:
the state machine is ``clients/ui/state.py`` (pure), driven by ``clients/ui/backend.py`` (the zenoh
client, the monitor timer, the thread pools). This module holds the routes and the launcher.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path

from core.arm import HOME
from core.errors import error_dict
from service.config import DEFAULT_ENDPOINT

from .backend import Backend

STATIC = Path(__file__).with_name("static")


# -- ASGI --------------------------------------------------------------------------------------

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")
TOKEN_COOKIE = "adl_ui_token"
TOKEN_HEADER = "x-adl-ui-token"


class _HostGuard:
    """Starlette's TrustedHostMiddleware, answering 403 (not 400) to a foreign Host: a page of another
    site that reaches this app through DNS rebinding (evil.example resolving to 127.0.0.1) is refused
    before any route runs."""

    def __init__(self, app, allowed_hosts):
        from starlette.middleware.trustedhost import TrustedHostMiddleware

        async def passed(scope, receive, send):
            scope["adl_host_ok"] = True
            await app(scope, receive, send)

        self.inner = TrustedHostMiddleware(passed, allowed_hosts=list(allowed_hosts), www_redirect=False)

    async def __call__(self, scope, receive, send):
        async def send_403(msg):
            if msg.get("type") in ("http.response.start", "websocket.http.response.start") and not scope.get("adl_host_ok"):
                msg = {**msg, "status": 403}
            await send(msg)

        await self.inner(scope, receive, send_403)


def allowed_hosts(host: str | None = None, extra=()) -> list[str]:
    """The Host names the page may be reached by: loopback, the address it is served on, and any given."""
    hosts = list(LOOPBACK_HOSTS)
    for h in (host, *extra):
        h = f"[{h}]" if h and ":" in h and not h.startswith("[") else h  # the Host header brackets IPv6
        if h and h not in ("0.0.0.0", "[::]") and h not in hosts:
            hosts.append(h)
    return hosts


def create_app(backend: Backend, allowed_origins: set[str] | None = None, token: str | None = None,
               hosts: list[str] | None = None):
    """The page's ASGI app. ``token``: the per-launch secret; state-changing calls and the websocket
    need it (cookie set when the page is opened with ``?token=``, or the X-ADL-UI-Token header).
    STOP needs no token: it is one press for the page, and stopping is refused to no page of this
    host. ``hosts``: the Host names accepted (default: loopback only)."""
    import hmac

    from starlette.applications import Starlette
    from starlette.requests import Request
    from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocket, WebSocketDisconnect

    def origin_ok(headers) -> bool:
        """Refuse other web sites driving the arm from the user's browser (CSRF): same host only."""
        origin = headers.get("origin")
        if origin is None:
            return True
        host = headers.get("host", "")
        return origin in (f"http://{host}", f"https://{host}") or (allowed_origins is not None and origin in allowed_origins)

    def cookie_name(conn) -> str:  # cookies ignore the port: one name per port, so two UIs on one host coexist
        return f"{TOKEN_COOKIE}_{conn.url.port or 80}"

    def token_ok(conn) -> bool:
        if token is None:
            return True
        # any one that matches: a stale cookie of an earlier launch must not hide the URL's new token
        given = (conn.headers.get(TOKEN_HEADER), conn.query_params.get("token"), conn.cookies.get(cookie_name(conn)))
        return any(g is not None and hmac.compare_digest(g.encode(), token.encode()) for g in given)

    def refused(what: str):
        return JSONResponse(error_dict("forbidden", f"{what}: open the page with the URL that `adl-motion ui` printed "
                                 "(it carries this launch's token)"), status_code=403)

    async def body(request: Request) -> dict:
        try:
            doc = await request.json()
        except ValueError:
            doc = {}
        return doc if isinstance(doc, dict) else {}

    def guarded(fn, need_token: bool = True):
        async def handler(request: Request):
            if not origin_ok(request.headers):
                return JSONResponse(error_dict("forbidden_origin", "requests from other sites are refused"), status_code=403)
            if need_token and not token_ok(request):
                return refused("this request has no valid token")
            return await fn(request)
        return handler

    async def index(request: Request):
        if not token_ok(request):
            return PlainTextResponse("This page needs the link that `adl-motion ui` printed when it started "
                                     "(http://127.0.0.1:PORT/?token=...).", status_code=403)
        resp = FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})
        if token is not None:  # the page's later calls and its websocket carry the token as a same-site cookie
            resp.set_cookie(cookie_name(request), token, httponly=True, samesite="strict")
        return resp

    async def state(request: Request):
        if request.query_params.get("heartbeat") and token_ok(request):
            backend.heartbeat()
        return JSONResponse(backend.snapshot())

    async def stop(request: Request):
        # STOP before anything else, even before reading the body; its own thread pool.
        reply = await asyncio.wrap_future(backend.submit_stop())
        return JSONResponse(reply, status_code=200 if reply.get("ok", True) else 503)

    async def select(request: Request):
        doc = await body(request)
        reply = backend.select(str(doc.get("adl", "")))
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def execute(request: Request):
        doc = await body(request)
        reply = await asyncio.to_thread(backend.execute, str(doc.get("plan_id", "")))
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def back(request: Request):
        reply = backend.back()
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def clear_fault(request: Request):
        reply = await asyncio.to_thread(backend.clear_fault)
        return JSONResponse(reply, status_code=200 if reply.get("ok") else 409)

    async def get_preview(request: Request):
        pv = backend.preview(request.path_params["plan_id"])
        if pv is None:
            return JSONResponse(error_dict("unknown_plan", "no preview for this plan"), status_code=404)
        return JSONResponse(pv)

    async def ws(websocket: WebSocket):
        if not origin_ok(websocket.headers) or not token_ok(websocket):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        loop = asyncio.get_running_loop()
        ev = asyncio.Event()
        item = backend.listen(loop, ev)
        backend.page_opened()

        async def sender():
            last = None
            while True:
                doc = json.dumps({"type": "state", "state": backend.snapshot()})
                if doc != last:
                    await websocket.send_text(doc)
                    last = doc
                ev.clear()
                with contextlib.suppress(asyncio.TimeoutError):
                    await asyncio.wait_for(ev.wait(), 1.0)

        task = asyncio.create_task(sender())
        try:
            while True:
                msg = await websocket.receive_text()
                try:
                    doc = json.loads(msg)
                except ValueError:
                    continue
                kind = doc.get("type") if isinstance(doc, dict) else None
                if kind == "stop":
                    backend.submit_stop()
                backend.heartbeat()
        except WebSocketDisconnect:
            pass
        finally:
            task.cancel()
            backend.unlisten(item)
            backend.page_closed()

    async def favicon(request: Request):
        return Response(status_code=204)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        backend.start()
        try:
            yield
        finally:
            await asyncio.to_thread(backend.close)

    routes = [
        Route("/", index),
        Route("/favicon.ico", favicon),
        Route("/api/state", state),
        Route("/api/preview/{plan_id}", get_preview),
        Route("/api/stop", guarded(stop, need_token=False), methods=["POST"]),
        Route("/api/select", guarded(select), methods=["POST"]),
        Route("/api/execute", guarded(execute), methods=["POST"]),
        Route("/api/back", guarded(back), methods=["POST"]),
        Route("/api/clear_fault", guarded(clear_fault), methods=["POST"]),
        WebSocketRoute("/ws", ws),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes, lifespan=lifespan)
    return _HostGuard(app, hosts or allowed_hosts())


def run_ui(port: int = 8765, host: str = "127.0.0.1", connect: str | None = None, arm: str = "xarm6",
           heartbeat_s: float = 2.0, seed: int = 1, with_sim: bool = False, allow_hosts=(), log_dir: str | None = None) -> dict | None:
    """Serve the page. ``with_sim``: also start the service and the simulated arm as children on
    ``connect`` (default tcp/127.0.0.1:7447), which must be free: the UI never attaches to a service
    it did not start unless it is run without ``--with-sim``."""
    import secrets
    import tempfile

    import uvicorn

    from clients.launcher import Children, require_free, tcp_host_port

    require_free(host if host not in ("0.0.0.0", "::") else "127.0.0.1", port, "the page's HTTP port", "--port")
    ep = connect or DEFAULT_ENDPOINT
    if with_sim and (hp := tcp_host_port(ep)) is not None:
        require_free(*hp, "the service endpoint", "--connect ENDPOINT (or drop --with-sim to use the running service)")
    token = secrets.token_urlsafe(24)
    logs = Path(log_dir or tempfile.mkdtemp(prefix="adl-ui-"))
    with Children() as kids:
        if with_sim:
            kids.start("the service (adl-motion serve)", ["serve", "--listen", ep], logs / "serve.log")
            kids.start("the simulated arm (adl-motion sim-arm)", ["sim-arm", "--connect", ep, "--q0", *map(str, HOME)],
                       logs / "sim-arm.log")
        backend = Backend(connect=connect, arm=arm, heartbeat_s=heartbeat_s, seed=seed)
        app = create_app(backend, token=token, hosts=allowed_hosts(host, allow_hosts))
        shown = "127.0.0.1" if host in ("0.0.0.0", "::") else (f"[{host}]" if ":" in host else host)
        print(f"adl-motion ui: open http://{shown}:{port}/?token={token}", flush=True)
        print(f"  service {ep}" + (f" (started here; logs in {logs})" if with_sim else "") + "; Ctrl+C to quit", flush=True)
        server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", ws="websockets-sansio",
                                               lifespan="on"))
        server.run()
    return None
