"""The arm's latched fault on the assistive page, in headless Chromium against the real service, planner
and simulated arm: a watchdog fault is made as tests/clients/test_sim_arm_clear_fault.py makes it (a
setpoint stream paused mid-motion, then resumed too far from the stopped arm), the page shows it in
plain words with nothing to choose, a helper clears it after the confirmation, and the next task runs
from where the arm holds. Screenshots in test-artifacts/ui/."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest

from clients.client import ServiceError
from clients.ui.words import fault_text
from harness.procs import wait_for
from tests.clients.test_sim_arm_clear_fault import _stream_with_a_gap
from tests.ui.conftest import audit, shot
from tests.ui.test_browser import _tab_to, open_ui, result, shortest, wait_screen, with_retries

pytestmark = pytest.mark.browser
# the rig's arm runs a 60-cycle (240 ms) watchdog: the pause must outlast it for the arm to stop itself
GAP_S = 0.6


def _arm_doc(rig) -> dict:
    """The arm's own latest state (adl/xarm6/state/arm0), as received."""
    with rig.rec.lock:
        return dict(rig.rec.last_doc["arm0"])


def _arm_q(rig) -> np.ndarray:
    return np.array(_arm_doc(rig)["q"])


def test_an_arm_fault_is_shown_cleared_from_the_page_and_the_next_task_runs(page, rig):
    open_ui(page, rig)
    try:
        _stream_with_a_gap(rig.client, _arm_doc(rig)["q"], gap_s=GAP_S)
        wait_screen(page, "screen-fault", 20000)
        wait_for(lambda: _arm_doc(rig)["mode"] == "fault", 10, "the arm in fault")
        fault = _arm_doc(rig)["fault"]
        assert fault["code"] == "setpoint_rejected" and fault["execution_id"] == "gap-test"
        # the arm's own fault, in words; its facts for a helper; nothing else can be chosen
        assert page.inner_text("#fault-text") == fault_text(fault)
        assert "holding where it stands" in page.inner_text("#fault-text")
        assert page.locator("#screen-choose").is_hidden() and page.locator("#stop-btn").is_visible()
        page.click("#screen-fault summary")
        facts = page.eval_on_selector_all("#fault-facts tr", "rs => rs.map(r => [r.cells[0].textContent, r.cells[1].textContent])")
        assert ["check", fault["check"]] in facts and ["joint", str(fault["joint"])] in facts
        assert page.inner_text("#fault-details") == fault["reason"]
        assert rig.http.post("/api/select", content='{"adl": "table_pick"}').json()["error"]["code"] == "arm_fault"
        shot(page, "10-fault")
        assert audit(page, "fault") == []

        # the confirmation says the arm holds where it stands; Cancel leaves the fault as it was
        page.click("[data-action=clear-fault]")
        assert page.locator("#fault-confirm").is_visible() and page.locator("[data-action=clear-fault]").is_hidden()
        assert "hold where it stands" in page.inner_text("#fault-confirm-text")
        shot(page, "11-fault-confirm")
        page.click("[data-action=clear-fault-cancel]")
        assert page.locator("#fault-confirm").is_hidden() and _arm_doc(rig)["mode"] == "fault"

        wait_for(lambda: rig.arm_speed() < 0.01, 15, "the faulted arm at rest")
        q_held = _arm_q(rig)
        # by keyboard this time: the button is reachable, and the confirmation takes the focus
        page.evaluate("document.activeElement && document.activeElement.blur()")
        _tab_to(page, "[data-action=clear-fault]")
        page.keyboard.press("Enter")
        page.wait_for_function("document.activeElement && document.activeElement.id === 'clear-yes'")
        page.keyboard.press("Enter")
        wait_screen(page, "screen-choose", 20000)
        assert "cleared" in page.inner_text("#choose-notice") and "where it stands" in page.inner_text("#choose-notice")
        wait_for(lambda: _arm_doc(rig)["mode"] == "idle" and "fault" not in _arm_doc(rig), 5, "the arm's fault cleared")
        assert np.abs(_arm_q(rig) - q_held).max() < 0.01, "the arm held where it stood"
        assert page.locator("#choose-rest").is_visible()  # away from rest: the way back is offered
        shot(page, "12-fault-cleared")

        # the next task: planned from where the arm holds, run to the end
        target = shortest(rig)

        def drive():
            page.click(f"[data-adl={target}]")
            wait_screen(page, "screen-preview", 90000)
            page.click("#go-btn")
            wait_screen(page, "screen-executing")
            return result(page, rig)

        res = with_retries(rig, page, drive)
        assert res["event"] == "done", res
        goal = np.array(rig.client.fetch(rig.state()["execution"]["plan_id"])["q"][-1])
        wait_for(lambda: np.abs(_arm_q(rig) - goal).max() < 0.01, 10, "the arm at the task's goal")
        shot(page, "13-after-fault-done")
    finally:  # never leave the shared rig's arm in fault for the next test
        with contextlib.suppress(ServiceError, KeyError):
            if _arm_doc(rig)["mode"] == "fault":
                wait_for(lambda: rig.arm_speed() < 0.01, 15, "the arm at rest")
                rig.client.clear_fault("arm0")
