"""Browser-test rig: the real service (real planner), the simulated arm, ``adl-motion ui``, headless Chromium.

Everything runs as subprocesses on free loopback ports and is terminated at the end of the module.
Chromium is Debian's (/usr/bin/chromium, installed by .ci/run); if it is missing the rig tries
``apt-get install -y chromium`` once and skips only if that is impossible.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import httpx2
import numpy as np
import pytest

from core.arm import HOME
from harness.e2e_helpers import Recorder, retry_on_stall
from harness.procs import ROOT, free_port, ready_client, spawn, terminate, wait_for

CHROMIUM = os.environ.get("ADL_CHROMIUM", "/usr/bin/chromium")
ARTIFACTS = ROOT / "test-artifacts" / "ui"
CHROME_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _ensure_chromium() -> str | None:
    """Path of a usable chromium, or the reason there is none."""
    if not (Path(CHROMIUM).exists() or shutil.which("chromium")):
        if os.geteuid() == 0 and shutil.which("apt-get"):
            env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
            for cmd in (["apt-get", "install", "-y", "-q", "chromium"], ["apt-get", "update", "-q"],
                        ["apt-get", "install", "-y", "-q", "chromium"]):
                with contextlib.suppress(Exception):
                    subprocess.run(cmd, env=env, capture_output=True, timeout=900)
                if Path(CHROMIUM).exists():
                    break
    path = CHROMIUM if Path(CHROMIUM).exists() else shutil.which("chromium")
    if not path:
        return None
    return path


@pytest.fixture(scope="session")
def chromium_path():
    path = _ensure_chromium()
    if path is None:
        pytest.skip("Debian's chromium is not installed and `apt-get install -y chromium` was not possible here "
                    "(not root, no apt-get, or no package source); .ci/run installs it")
    return path


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


class Rig:
    def __init__(self, url: str, client, recorder, tmp: Path, token: str):
        self.url, self.client, self.rec, self.tmp, self.token = url, client, recorder, tmp, token
        self.http = httpx2.Client(base_url=url, timeout=30, headers={"Content-Type": "application/json",
                                                                     "X-ADL-UI-Token": token})
        self.notes: list[str] = []

    def state(self) -> dict:
        return self.http.get("/api/state").json()

    def back_to_choose(self) -> None:
        wait_for(lambda: self.state()["phase"] not in ("executing", "stopping", "planning"), 60, "ui idle")
        self.http.post("/api/back", content="{}")

    def arm_q(self) -> np.ndarray:
        return np.array(self.client.status()["arm"]["q"])

    def arm_speed(self) -> float:
        st = self.rec.last_state()
        return float(np.abs(st[2]).max()) if st else float("nan")

    def home(self) -> None:
        """Put the arm back at rest through the service (between tests); one retry, on a measured stall only.
        A fault an earlier test left latched in the arm (that test has its own verdict) is cleared first, as a
        caregiver would, and noted: one test's fault must not fail every test after it."""
        arm = self.client.status()["arm"]
        if arm.get("mode") == "fault":
            wait_for(lambda: self.arm_speed() < 0.01, 30, "the faulted arm at rest", interval=0.1)
            self.client.clear_fault(arm["arm_id"])
            self.notes.append(f"cleared a fault an earlier test left: {self.rec.last_doc.get(arm['arm_id'], {}).get('fault')}")
            wait_for(lambda: self.state()["phase"] != "fault", 30, "the page's fault cleared")
        self.back_to_choose()
        early: list = []
        for _ in range(3):  # a done motion, then (at most once) a retry after a measured stall, then the check
            wait_for(lambda: self.client.status()["state"] == "idle", 30, "service idle")
            q = self.arm_q()
            if np.abs(q - HOME).max() <= 0.005:
                return
            t_from = time.monotonic()
            plan = self.client.plan({"joints": HOME, "start": q.tolist(), "scene": "default", "seed": 1}, timeout=60)
            ev = self.client.execute(plan["plan_id"], connect=True).wait(plan["duration_s"] + 30)
            if ev["event"] == "done":
                time.sleep(0.2)
                continue
            retry_on_stall(early, self.rec, t_from, ev, "the arm back at rest")
            self.notes.append(f"home: {ev['event']} {ev.get('reason')}")
            time.sleep(1.0)
        assert np.abs(self.arm_q() - HOME).max() <= 0.01, "could not put the arm back at rest"


def ui_token(log: Path, timeout: float = 60.0) -> str:
    """The per-launch token from the URL that `adl-motion ui` prints (what a person copies)."""
    def found():
        m = re.search(r"open http://\S+/\?token=(\S+)", log.read_text(errors="replace")) if log.exists() else None
        return m and m.group(1)
    return wait_for(found, timeout, "the ui's printed URL")


@pytest.fixture(scope="session")
def rig(tmp_path_factory, chromium_path):

    tmp = tmp_path_factory.mktemp("ui")
    zport, hport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    # Heartbeat and watchdog widened as in tests/service/test_e2e.py: this shared VM stalls for
    # 40-150 ms at a time; the defaults are tested there.
    procs = []
    try:
        procs.append(spawn(["serve", "--listen", ep, "--workers", "1", "--heartbeat-ms", "250"], tmp / "serve.log"))
        procs.append(spawn(["sim-arm", "--connect", ep, "--wait", "30", "--watchdog-cycles", "60", "--q0", *map(str, HOME)],
                           tmp / "arm.log"))
        procs.append(spawn(["ui", "--port", str(hport), "--connect", ep, "--heartbeat-s", "2"], tmp / "ui.log"))
        client = ready_client(zport, workers=1, arm=True, timeout=90)
        rec = Recorder(client)
        url = f"http://127.0.0.1:{hport}"
        token = ui_token(tmp / "ui.log")
        r = Rig(url, client, rec, tmp, token)
        # the page lists ADLs once the UI has planned each through the service
        wait_for(lambda: r.state()["checking"] == 0, 180, "feasibility of every ADL", interval=0.5)
        yield r
        rec.close()
        client.close()
        r.http.close()
    finally:
        for p in reversed(procs):
            terminate(p)
        for name in ("serve.log", "arm.log", "ui.log"):
            with contextlib.suppress(Exception):
                shutil.copy(tmp / name, ARTIFACTS / name)


@pytest.fixture(scope="session")
def browser_ctx(chromium_path, artifacts):
    from playwright.sync_api import sync_playwright

    profile = tempfile.mkdtemp(prefix="adl-ui-chromium-")
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(profile, executable_path=chromium_path, headless=True, args=CHROME_ARGS,
                                                   viewport={"width": 1366, "height": 900})
        try:
            yield ctx
        finally:
            ctx.close()
    shutil.rmtree(profile, ignore_errors=True)


@pytest.fixture
def page(browser_ctx, rig):
    rig.home()
    pg = browser_ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.set_default_timeout(30000)
    yield pg
    with contextlib.suppress(Exception):
        pg.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


def audit(page, name: str) -> list[dict]:
    """axe-core (bundled by axe-playwright-python, offline): serious and critical violations."""
    from axe_playwright_python.sync_playwright import Axe

    res = Axe().run(page)
    violations = res.response["violations"]
    (ARTIFACTS / f"axe-{name}.json").write_text(json.dumps(violations, indent=1))
    return [{"id": v["id"], "impact": v["impact"], "help": v["help"], "nodes": [n["target"] for n in v["nodes"]][:5]}
            for v in violations if v["impact"] in ("serious", "critical")]


def shot(page, name: str) -> Path:
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=False)
    return path
