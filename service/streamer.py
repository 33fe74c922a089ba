"""The streamer: the service's real-time front end, in a process of its own.

Why a process: the 250 Hz stream and the arm's state heartbeat must not wait for the query handlers.
In one interpreter they share the GIL with every plan, fetch and status request (JSON, pydantic,
megabyte trajectory files), and under 16 concurrent clients the stream fell 40-100 ms behind and
every execution aborted on its heartbeat (docs/RELIABILITY.md §3). So the streamer process

- opens the service's zenoh session as configured (``--listen`` / ``--config``: the peer that the
  arm, UI clients and routers connect to) and routes for it;
- runs the ``Executor`` (setpoints, state, liveliness of arm and clients, status events) and answers
  ``adl/<arm>/stop`` itself, so STOP never queues behind planning traffic;
- listens on a private unix socket (a 0700 directory of its own) to which the server process (plan,
  plans, feasibility, execute, service/status) connects as a zenoh client; with access control on,
  that link is the subject ``adl_service_core`` (link protocol ``unixsock-stream``, nothing else);
- takes ``execute`` / ``status`` from the server over a pipe (``Streamer``, the server-side proxy).

Faults: the server process dying closes the pipe, and the streamer stops any motion (jerk-limited)
and exits; the streamer dying is seen by the server, which starts a new one on the same endpoints
(the arm's own watchdog has stopped the arm meanwhile, within 3 cycles).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import multiprocessing as mp
import os
import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from core.errors import AdlMotionError, InvalidInput

from .executor import ExecutorConfig

log = logging.getLogger("adl_motion.streamer")
CORE_SUBJECT = "adl_service_core"
_ACL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


@dataclass(frozen=True)
class StreamerOptions:
    arm: str
    config_file: str | None = None
    listen: str | None = None
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    core_endpoint: str = ""  # unixsock-stream/<path>, set by Streamer
    start_timeout_s: float = 60.0


def core_client_config(endpoint: str):
    """The server process's session: a zenoh client of the streamer over the private unix socket."""
    from .config import client_config

    return client_config(connect=endpoint)


def front_config(opts: StreamerOptions):
    """The service's configured session plus the private core endpoint (and its ACL subject)."""
    from .config import service_config

    c = service_config(opts.config_file, opts.listen)
    listen = _get(c, "listen/endpoints")
    if isinstance(listen, dict):  # per-mode lists: add to each
        listen = {m: [*(eps or []), opts.core_endpoint] for m, eps in listen.items()}
    else:
        listen = [*(listen or []), opts.core_endpoint]
    c.insert_json5("listen/endpoints", json.dumps(listen))
    protocols = _get(c, "transport/link/protocols")
    if protocols:  # a whitelist (e.g. tls only): the core link needs unix sockets too
        c.insert_json5("transport/link/protocols", json.dumps(sorted({*protocols, "unixsock-stream"})))
    acl = _get(c, "access_control")
    if isinstance(acl, dict) and acl.get("enabled"):
        rule = {"id": CORE_SUBJECT, "permission": "allow", "flows": ["ingress", "egress"],
                "messages": _ACL_MESSAGES, "key_exprs": [f"adl/{opts.arm}/**"]}
        acl["rules"] = [*acl.get("rules", []), rule]
        acl["subjects"] = [*acl.get("subjects", []), {"id": CORE_SUBJECT, "link_protocols": ["unixsock-stream"]}]
        acl["policies"] = [*acl.get("policies", []), {"id": CORE_SUBJECT, "rules": [CORE_SUBJECT],
                                                      "subjects": [CORE_SUBJECT]}]
        c.insert_json5("access_control", json.dumps(acl))
    return c


def _get(c, key: str):
    try:
        return json.loads(c.get_json(key))
    except Exception:  # noqa: BLE001 - not set
        return None


# -- the streamer process -----------------------------------------------------------------------
def _main(opts: StreamerOptions, rpc: Connection) -> None:
    import zenoh

    from planner.robot_model import RobotModel

    from . import protocol as P
    from .config import Keys, boost_priority, realtime_thread
    from .executor import Executor
    from .plan_store import StoredPlan
    from .queries import configure_logging, guarded, log_line, payload, reply

    configure_logging()
    sys.setswitchinterval(0.0005)
    boost_priority(-15)  # above the server process and its planning workers (-10 / default)
    # Real time for every thread of this process (zenoh's inherit it from here; the stream thread goes
    # higher): a normal-priority thread holding the GIL and preempted by the load would stall the stream.
    realtime_thread(5)
    keys = Keys(opts.arm)
    try:
        session = zenoh.open(front_config(opts))
    except Exception as e:  # noqa: BLE001
        rpc.send({"ok": False, "error": str(e).splitlines()[0][:300] if str(e) else type(e).__name__})
        return

    def on_event(ev: dict) -> None:
        if ev["event"] != "progress":
            log_line({"event": ev["event"], "execution_id": ev["execution_id"],
                      **{k: ev[k] for k in ("reason", "final_error_rad", "timing") if k in ev}})

    executor = Executor(session, keys, RobotModel.default().limits, opts.executor, on_event=on_event)

    def on_stop(query, rid: str) -> None:
        # Stop first, validate after: a malformed stop request still stops the arm.
        t0 = time.perf_counter()
        warning = reason = None
        try:
            reason = P.parse(P.StopRequest, payload(query)).reason
        except InvalidInput as e:
            warning = f"request ignored ({e.message}); stopped anyway"
        out = executor.stop(reason or "stop requested")
        if warning:
            out["warning"] = warning
        reply(query, rid, keys.stop, out, t0, execution_id=out.get("execution_id"))

    stop_q = session.declare_queryable(keys.stop, guarded(keys.stop, on_stop))
    rpc.send({"ok": True, "pid": os.getpid()})
    try:
        while True:
            try:
                op, args = rpc.recv()
            except (EOFError, OSError):
                log_line({"event": "streamer_orphaned", "message": "the server process is gone; stopping"})
                break
            try:
                if op == "execute":
                    plan = StoredPlan(plan_id=args["plan_id"], summary={}, trajectory_json=b"", t=np.zeros(0),
                                      q=args["q"], qd=args["qd"], qdd=args["qdd"], dt=args["dt"], meta=args["meta"])
                    out = executor.execute(plan, connection=args["connection"], arm_id=args["arm_id"],
                                           client_id=args["client_id"], on_client_loss=args["on_client_loss"])
                elif op == "arm_start":
                    out = executor.arm_start(args["arm_id"], for_execute=args["for_execute"])
                elif op == "status":
                    out = executor.status()
                elif op == "stop":
                    out = executor.stop(args)
                elif op == "close":
                    rpc.send({"ok": True})
                    break
                else:
                    out = {"ok": False, "error": {"code": "internal_error", "message": f"unknown streamer op {op!r}"}}
            except Exception as e:  # noqa: BLE001 - the streamer outlives a bad call
                log.exception("streamer op %s failed", op)
                out = {"ok": False, "error": {"code": "internal_error", "message": f"{type(e).__name__}: {e}"}}
            rpc.send(out)
    finally:
        try:
            executor.close()  # streams a jerk-limited stop of any motion first
        finally:
            try:
                stop_q.undeclare()
            except Exception:  # noqa: BLE001
                pass
            session.close()


# -- the server-side proxy -----------------------------------------------------------------------
class StreamerUnavailable(AdlMotionError):
    pass


class Streamer:
    """Starts and supervises the streamer process; ``execute``/``stop``/``status`` like an ``Executor``."""

    def __init__(self, opts: StreamerOptions, restart_backoff_s: float = 1.0):
        self._dir = tempfile.mkdtemp(prefix="adl-motion-")  # 0700: only this user reaches the core socket
        self.endpoint = f"unixsock-stream/{os.path.join(self._dir, 'core.sock')}"
        self.opts = dataclasses.replace(opts, core_endpoint=self.endpoint)
        self.restart_backoff_s = restart_backoff_s
        self._ctx = mp.get_context("spawn")  # no inherited zenoh state, and the pipe's EOF reaches the child
        self._lock = threading.Lock()  # one call on the pipe at a time
        self._closed = threading.Event()
        self.restarts = 0
        self._proc, self._conn = None, None
        try:
            self._start()
        except Exception:
            shutil.rmtree(self._dir, ignore_errors=True)
            raise
        self._watch = threading.Thread(target=self._supervise, name="streamer-watch", daemon=True)
        self._watch.start()

    def _start(self) -> None:
        sock = self.endpoint.split("/", 1)[1]
        if os.path.exists(sock):
            os.unlink(sock)
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_main, args=(self.opts, child), name="adl-motion-streamer", daemon=True)
        proc.start()
        child.close()
        if not parent.poll(self.opts.start_timeout_s):
            proc.kill()
            raise AdlMotionError(f"the streamer process did not start within {self.opts.start_timeout_s:.0f} s",
                                 code="zenoh_open_failed")
        try:
            hello = parent.recv()
        except EOFError:
            hello = {"ok": False, "error": f"the streamer process exited (code {proc.exitcode})"}
        if not hello.get("ok"):
            proc.join(2)
            raise AdlMotionError(f"cannot open the zenoh session ({hello.get('error')}); check --listen / --config "
                                 "(is the port in use? are the certificate paths right?)", code="zenoh_open_failed")
        self._proc, self._conn = proc, parent

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def _supervise(self) -> None:
        while not self._closed.is_set():
            proc = self._proc
            if proc is not None and not proc.is_alive() and not self._closed.is_set():
                log.error(json.dumps({"event": "streamer_died", "exitcode": proc.exitcode,
                                      "restart_in_s": self.restart_backoff_s}))
                time.sleep(self.restart_backoff_s)
                with self._lock:
                    if self._closed.is_set():
                        return
                    try:
                        self._start()
                        self.restarts += 1
                        log.info(json.dumps({"event": "streamer_restarted", "pid": self._proc.pid}))
                    except Exception as e:  # noqa: BLE001 - keep trying
                        log.error(json.dumps({"event": "streamer_restart_failed", "error": str(e)}))
            self._closed.wait(0.1)

    def _call(self, op: str, args: Any = None, timeout: float = 10.0) -> dict:
        with self._lock:
            conn, proc = self._conn, self._proc
            if conn is None or proc is None or not proc.is_alive():
                raise StreamerUnavailable("the service's streamer process is restarting; retry in a second",
                                          code="streamer_unavailable", retry_after_s=self.restart_backoff_s + 1)
            try:
                conn.send((op, args))
                if not conn.poll(timeout):
                    raise StreamerUnavailable(f"the streamer did not answer {op!r} within {timeout:.0f} s; retry",
                                              code="streamer_unavailable", retry_after_s=1.0)
                return conn.recv()
            except (EOFError, OSError, BrokenPipeError):
                raise StreamerUnavailable("the service's streamer process went away; retry in a second",
                                          code="streamer_unavailable", retry_after_s=self.restart_backoff_s + 1) from None

    def execute(self, plan, connection=None, arm_id: str | None = None, client_id: str | None = None,
                on_client_loss: str = "stop") -> dict:
        return self._call("execute", {"plan_id": plan.plan_id, "q": plan.q, "qd": plan.qd, "qdd": plan.qdd,
                                      "dt": plan.dt, "meta": dict(plan.meta), "connection": connection,
                                      "arm_id": arm_id, "client_id": client_id, "on_client_loss": on_client_loss})

    def arm_start(self, arm_id: str | None = None, for_execute: bool = True) -> dict:
        """The arm a plan or an execution starts from (``Executor.arm_start``)."""
        return self._call("arm_start", {"arm_id": arm_id, "for_execute": for_execute}, timeout=5.0)

    def stop(self, reason: str | None = None) -> dict:
        return self._call("stop", reason)

    def status(self) -> dict:
        try:
            out = self._call("status", timeout=5.0)
        except StreamerUnavailable as e:
            return {"state": "unknown", "execution": None, "arm": {"arm_id": None, "alive": None, "state_age_ms": None,
                                                                   "q": None, "seq": None, "mode": None},
                    "arms": [], "arm_states_invalid": None,
                    "streamer": {"up": False, "message": e.message, "restarts": self.restarts}}
        return {**out, "streamer": {"up": True, "pid": self.pid, "restarts": self.restarts}}

    def close(self) -> None:
        self._closed.set()
        try:
            self._call("close", timeout=5.0)  # the child stops any motion, then exits
        except StreamerUnavailable:
            pass
        with self._lock:
            if self._proc is not None:
                self._proc.join(5.0)
                if self._proc.is_alive():
                    self._proc.kill()
            if self._conn is not None:
                self._conn.close()
        shutil.rmtree(self._dir, ignore_errors=True)


__all__ = ["Streamer", "StreamerOptions", "StreamerUnavailable", "core_client_config", "front_config"]
