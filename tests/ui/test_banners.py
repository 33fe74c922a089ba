"""The page's connection banners in headless Chromium, with processes of its own (not the shared rig,
because the service and the arm are killed here): the arm going away, the service going away, and
both banners clearing when each comes back with no manual step."""

from __future__ import annotations

import contextlib
import os
import signal
import urllib.request

import pytest

from harness.procs import FAKE, free_port, ready_client, spawn, terminate, wait_for
from tests.ui.conftest import shot, ui_token

pytestmark = pytest.mark.browser
HIDDEN = "document.getElementById('banner').hidden"


def _says(text: str) -> str:
    return f"!document.getElementById('banner').hidden && document.getElementById('banner').textContent.includes({text!r})"


def test_banners_name_a_lost_arm_and_a_lost_service_and_clear_when_they_return(browser_ctx, tmp_path):
    zport, hport = free_port(), free_port()
    ep = f"tcp/127.0.0.1:{zport}"
    serve_args = ["serve", "--listen", ep, "--workers", "1", "--heartbeat-ms", "250", "--planner-factory", FAKE]
    arm_args = ["sim-arm", "--connect", ep, "--wait", "30", "--watchdog-cycles", "60"]
    procs = {"serve": spawn(serve_args, tmp_path / "serve.log"), "arm": spawn(arm_args, tmp_path / "arm.log"),
             "ui": spawn(["ui", "--port", str(hport), "--connect", ep, "--heartbeat-s", "2"], tmp_path / "ui.log")}
    page = None
    errors: list[str] = []
    try:
        ready_client(zport, workers=1, arm=True, timeout=90).close()
        token = ui_token(tmp_path / "ui.log")
        wait_for(lambda: urllib.request.urlopen(f"http://127.0.0.1:{hport}/?token={token}", timeout=2).status == 200, 60,
                 "the UI's page")
        page = browser_ctx.new_page()
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(f"http://127.0.0.1:{hport}/?token={token}&reset=1")
        page.wait_for_function(HIDDEN, timeout=60000)  # service and arm connected: no banner

        terminate(procs.pop("arm"))  # the arm is switched off
        page.wait_for_function(_says("The arm is not connected"), timeout=30000)
        assert "bad" in page.get_attribute("#banner", "class")
        assert page.text_content("#conn-arm") == "Arm: not connected"
        assert page.text_content("#conn-service") == "Service: connected"
        shot(page, "banner-arm-lost")
        procs["arm"] = spawn(arm_args, tmp_path / "arm2.log")  # switched on again
        page.wait_for_function(HIDDEN, timeout=60000)

        os.killpg(procs["serve"].pid, signal.SIGKILL)  # the service dies (streamer, server and worker)
        page.wait_for_function(_says("No connection to the arm service"), timeout=30000)
        assert page.text_content("#conn-service") == "Service: not connected"
        shot(page, "banner-service-lost")
        terminate(procs.pop("serve"))
        procs["serve"] = spawn(serve_args, tmp_path / "serve2.log")  # restarted on the same endpoint
        page.wait_for_function(HIDDEN, timeout=90000)  # the UI's session and the arm reconnect by themselves
    finally:
        if page is not None:
            with contextlib.suppress(Exception):
                page.close()
        for p in reversed(list(procs.values())):
            terminate(p)
    assert not errors, f"JavaScript errors on the page: {errors}"
