"""Zenoh session configuration and the key names (docs/PROTOCOL.md).

Defaults are loopback-only: the service is a peer listening on ``tcp/127.0.0.1:7447``; the arm and
clients are zenoh *clients* of it (a peer routes for its clients, and a client opens no listening
socket). Multicast scouting is off. The link lease is short (1 s instead of zenoh's 10 s) so a dead
peer's liveliness token disappears quickly; the 40 ms state heartbeat still is the safety watchdog.
``--config FILE.json5`` replaces all of this with any zenoh configuration (routers, TLS, ACL).
"""

from __future__ import annotations

import contextlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import zenoh

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
INSTANCE_ID_RE = r"[A-Za-z0-9_.-]{1,64}"  # one key chunk: no '/', '*', '$', '?', '#'


def new_instance_id() -> str:
    """A fresh instance id: host and pid (readable in logs) plus 4 random hex digits (unique across restarts)."""
    import os
    import re
    import socket
    import uuid

    host = re.sub(r"[^A-Za-z0-9_.-]", "-", socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}-{uuid.uuid4().hex[:4]}"
DEFAULT_ARM = "xarm6"
DEFAULT_ARM_ID = "arm0"  # an arm controller's id when none is configured (sim-arm --arm-id)
ARM_ID_RE = r"[A-Za-z0-9_.-]{1,64}"  # one key chunk, as instance ids
LEASE_MS = 1000
KEEP_ALIVE = 4  # keep-alives per lease


@dataclass(frozen=True)
class Keys:
    """Every key expression of one arm, ``adl/<arm>/...``."""

    arm: str = DEFAULT_ARM

    def _k(self, suffix: str) -> str:
        return f"adl/{self.arm}/{suffix}"

    @property
    def plan(self) -> str:
        return self._k("plan")

    @property
    def plans(self) -> str:
        return self._k("plans/**")

    def plan_key(self, plan_id: str) -> str:
        return self._k(f"plans/{plan_id}")

    @property
    def feasibility(self) -> str:
        return self._k("feasibility")

    @property
    def execute(self) -> str:
        return self._k("execute")

    @property
    def stop(self) -> str:
        return self._k("stop")

    @property
    def service_status(self) -> str:
        return self._k("service/status")

    @property
    def setpoints(self) -> str:
        return self._k("setpoints")

    @property
    def state(self) -> str:
        """Every arm's state stream (subscribers): ``adl/<arm>/state/<arm_id>``."""
        return self._k("state/**")

    def arm_state(self, arm_id: str) -> str:
        """``adl/<arm>/state/<arm_id>``: one arm controller's 250 Hz state (the id in the key lets an ACL bind
        it to that arm's certificate)."""
        return self._k(f"state/{arm_id}")

    @property
    def status(self) -> str:
        return self._k("status")

    @property
    def arm_events(self) -> str:
        return self._k("arm/events")

    @property
    def alive_service(self) -> str:
        return self._k("alive/service")

    def alive_instance(self, instance_id: str = "*") -> str:
        """``adl/<arm>/alive/service/<id>``: one service instance (discovered by liveliness get)."""
        return self._k(f"alive/service/{instance_id}")

    def instance(self, instance_id: str, suffix: str) -> str:
        """``adl/<arm>/instances/<id>/<suffix>``: a queryable of exactly one instance (routed fan-out)."""
        return self._k(f"instances/{instance_id}/{suffix}")

    def clear_fault(self, arm_id: str) -> str:
        """``adl/<arm>/clear_fault/<arm_id>``: one arm controller's clear-fault queryable (docs/PROTOCOL.md)."""
        return self._k(f"clear_fault/{arm_id}")

    def alive_arm(self, arm_id: str = "*") -> str:
        """``adl/<arm>/alive/arm/<arm_id>``: one arm controller's presence."""
        return self._k(f"alive/arm/{arm_id}")

    def alive_client(self, client_id: str = "*") -> str:
        """``adl/<arm>/alive/client/<id>``: a UI client's presence; an execution it started stops when it goes."""
        return self._k(f"alive/client/{client_id}")


def _base(mode: str) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/link/tx/lease", str(LEASE_MS))
    c.insert_json5("transport/link/tx/keep_alive", str(KEEP_ALIVE))
    # Setpoints and states are express, one batch each: with zenoh's default of 2 batches per
    # priority queue, a short scheduling stall of the TX thread drops them. 16 (zenoh's maximum) = 64 ms of stream.
    c.insert_json5("transport/link/tx/queue/size/real_time", "16")
    c.insert_json5("transport/link/tx/queue/size/data", "16")
    return c


def service_config(config_file: str | Path | None = None, listen: str | None = None) -> zenoh.Config:
    """The service's session: a loopback peer, or the given json5 file (``listen`` still overrides)."""
    if config_file:
        c = zenoh.Config.from_file(str(config_file))
    else:
        c = _base("peer")
        c.insert_json5("listen/endpoints", json.dumps([DEFAULT_ENDPOINT]))
    if listen:
        c.insert_json5("listen/endpoints", json.dumps([listen]))
    return c


def client_config(config_file: str | Path | None = None, connect: str | None = None) -> zenoh.Config:
    """A client of the service (arm, CLI, UI, tests): connects, never listens."""
    if config_file:
        c = zenoh.Config.from_file(str(config_file))
    else:
        c = _base("client")
        c.insert_json5("connect/endpoints", json.dumps([DEFAULT_ENDPOINT]))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps([connect]))
    return c


def boost_priority(nice: int = -10) -> bool:
    """Best effort: raise this process's CPU priority before its threads start (they inherit it).

    The streamer and the arm run 4 ms loops on machines that also plan; without this, a busy CPU
    can delay a loop past the 40 ms heartbeat. Needs CAP_SYS_NICE; silently skipped otherwise.
    """
    import os

    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return True
    except (OSError, AttributeError):
        return False


@contextlib.contextmanager
def restored_scheduling():
    """Undo at the end of the block (or of the function it decorates) what it did to the calling thread's
    nice value and scheduling policy and to the interpreter's switch interval (``boost_priority``,
    ``realtime_thread``). A sim arm or service run in-process (a test, a script) must not leave its
    caller's thread real-time: every process that thread starts later would inherit SCHED_FIFO."""
    import os

    interval = sys.getswitchinterval()
    try:
        saved = os.getpriority(os.PRIO_PROCESS, 0), os.sched_getscheduler(0), os.sched_getparam(0)
    except (OSError, AttributeError):
        saved = None
    try:
        yield
    finally:
        sys.setswitchinterval(interval)
        if saved is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, saved[1], saved[2])
            with contextlib.suppress(OSError):
                os.setpriority(os.PRIO_PROCESS, 0, saved[0])


def realtime_thread(priority: int = 10) -> bool:
    """Best effort: SCHED_FIFO for the calling thread (the 250 Hz loops only; they sleep most of a cycle)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (OSError, AttributeError):
        return False
