"""Real processes on loopback for the service tests: a random free port each, always cleaned up."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from clients.launcher import die_with_parent

ROOT = Path(__file__).resolve().parents[1]
FAKE = "harness.fake_planner:FakePlanner"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("RUST_LOG", "error")
    return env


def spawn(args: list[str], log_path: Path) -> subprocess.Popen:
    """``adl-motion <args>`` in a session of its own, its output in ``log_path``; it gets SIGTERM if the
    test process dies (a SIGKILLed pytest runs no fixture's clean-up)."""
    log = open(log_path, "wb")
    return subprocess.Popen([sys.executable, "-m", "clients.cli", *args], cwd=ROOT, env=_env(),
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True, preexec_fn=die_with_parent)


def terminate(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGTERM, then SIGKILL of the process group (the service's workers included)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(2)


def wait_for(pred, timeout: float, what: str, interval: float = 0.05):
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        try:
            v = pred()
            if v:
                return v
        except Exception as e:  # noqa: BLE001
            last = e
        time.sleep(interval)
    raise TimeoutError(f"{what} not ready within {timeout} s ({last})")


@contextlib.contextmanager
def service(tmp: Path, port: int, workers: int = 1, queue: int = 8, factory: str = FAKE, heartbeat_ms: float = 40,
            instance_id: str | None = None, config: Path | None = None):
    """``adl-motion serve`` listening on loopback ``port`` (with ``config``: that zenoh config, e.g. ``peer_to_router``)."""
    extra = (["--instance-id", instance_id] if instance_id else []) + (["--config", str(config)] if config else [])
    proc = spawn(["serve", "--listen", f"tcp/127.0.0.1:{port}", "--workers", str(workers), "--queue", str(queue),
                  "--planner-factory", factory, "--heartbeat-ms", str(heartbeat_ms), *extra],
                 tmp / f"serve-{instance_id or port}.log")
    try:
        yield proc
    finally:
        terminate(proc)


@contextlib.contextmanager
def zenoh_router(tmp: Path, port: int):
    """``adl-motion router`` (clients/zenoh_router.py) listening on loopback ``port``; yields its endpoint."""
    proc = spawn(["router", "--listen", f"tcp/127.0.0.1:{port}"], tmp / f"router-{port}.log")
    try:
        def up():
            if proc.poll() is not None:
                raise RuntimeError(f"router exited with {proc.returncode}: {(tmp / f'router-{port}.log').read_text()[-500:]}")
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return True
        wait_for(up, 20, f"zenoh router on {port}", interval=0.1)
        yield f"tcp/127.0.0.1:{port}"
    finally:
        terminate(proc)


def peer_to_router(tmp: Path, router: str, name: str = "peer") -> Path:
    """A zenoh json5 config: a peer that connects to ``router`` (docs/FEASIBILITY.md; serve's --listen adds its own endpoint)."""
    path = tmp / f"{name}.json5"
    path.write_text(
        "{\n"
        '  mode: "peer",\n'
        f'  connect: {{ endpoints: ["{router}"] }},\n'
        "  scouting: { multicast: { enabled: false } },\n"
        "  transport: { link: { tx: { lease: 1000, keep_alive: 4, queue: { size: { real_time: 16, data: 16 } } } } },\n"
        "}\n")
    return path


@contextlib.contextmanager
def sim_arm(tmp: Path, port: int, name: str = "arm", watchdog_cycles: int = 3, arm_id: str | None = None,
            q0=None, plant_seed: int | None = 0):
    """``adl-motion sim-arm``; by default its plant differs from the model (clients/sim_plant.py, seeded)."""
    extra = (["--arm-id", arm_id] if arm_id else []) + (["--q0", *map(str, q0)] if q0 is not None else [])
    extra += [] if plant_seed is None else ["--plant-seed", str(plant_seed)]
    proc = spawn(["sim-arm", "--connect", f"tcp/127.0.0.1:{port}", "--wait", "20", "--watchdog-cycles",
                  str(watchdog_cycles), *extra], tmp / f"{name}-{port}.log")
    try:
        yield proc
    finally:
        terminate(proc)


def ready_client(port: int, workers: int = 1, arm: bool = True, timeout: float = 90.0):
    """A client once the service answers with all workers and its connection verifier ready (and the arm
    streams state)."""
    from clients.client import Client

    c = wait_for(lambda: Client(connect=f"tcp/127.0.0.1:{port}", timeout_s=30), timeout, "service session")

    def ready():
        st = c.status()
        return st["workers"]["ready"] == workers and st.get("connection_verifier") != "warming" and (not arm or (st["arm"]["alive"] and st["arm"]["state_age_ms"] is not None
                                                                 and st["arm"]["state_age_ms"] < 200))
    wait_for(ready, timeout, "service workers / arm", interval=0.1)
    return c


def plan_from_arm(c, goal, **extra) -> dict:
    start = c.status()["arm"]["q"]
    return c.plan({"joints": list(goal), "start": start, **extra})
