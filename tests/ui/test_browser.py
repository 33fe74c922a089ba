"""The assistive page in headless Chromium against the real service, planner and simulated arm.

Screenshots and axe reports go to test-artifacts/ui/. No timing assertions: waits have generous
timeouts; an execution aborted by a stall of this shared VM is retried once, only on measured evidence
of the stall (harness/e2e_helpers.retry_on_stall), never after an arm fault.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from harness.procs import wait_for
from planner.robot_model import RobotModel
from harness.e2e_helpers import retry_on_stall
from harness.procs import wait_for
from tests.ui.conftest import audit, shot

pytestmark = pytest.mark.browser
LIM = RobotModel.default().limits


def open_ui(page, rig, query: str = "reset=1"):
    page.goto(f"{rig.url}/?token={rig.token}&{query}")
    page.wait_for_selector("#screen-choose:not([hidden]) [data-adl]")


def screen_id(page) -> str:
    return page.evaluate("document.querySelector('main > .screen:not([hidden])').id")


def wait_screen(page, sid: str, timeout: float = 60000):
    page.wait_for_selector(f"#{sid}:not([hidden])", timeout=timeout)


def feasible(rig) -> list[dict]:
    return [a for a in rig.state()["adls"] if a["status"] == "feasible"]


def shortest(rig) -> str:
    return min(feasible(rig), key=lambda a: a["duration_s"])["id"]


def longest_below(rig, limit: float = 12.0) -> str:
    ok = [a for a in feasible(rig) if a["duration_s"] <= limit]
    return max(ok, key=lambda a: a["duration_s"])["id"]


def result(page, rig, timeout: float = 90000) -> dict:
    wait_screen(page, "screen-finished", timeout)
    return rig.state()["result"]


def with_retries(rig, page, drive) -> dict:
    """``drive()`` goes from the task list to the finished screen; run once more only after an abort that a
    measured stall of this machine explains (harness/e2e_helpers.retry_on_stall; never arm_fault)."""
    early: list = []
    while True:
        t_from = time.monotonic()
        res = drive()
        if res["event"] != "aborted":
            return res
        retry_on_stall(early, rig.rec, t_from, res, "the task to its finished screen")
        rig.notes.append(f"aborted by a measured stall, retried once: {early}")
        rig.home()
        wait_screen(page, "screen-choose")


def moving_fraction(rig, at_least: float, timeout: float = 30.0) -> None:
    def ok():
        s = rig.state()
        if s["phase"] != "executing":
            return s["phase"] != "executing" and s["phase"] is not None and "left"
        return s["execution"]["fraction"] >= at_least and rig.arm_speed() > 0.02
    wait_for(ok, timeout, f"execution past {at_least:.0%}", interval=0.15)


def test_choose_screen_feasible_first_infeasible_with_reasons(page, rig):
    open_ui(page, rig)
    s = rig.state()
    ids = [a["id"] for a in s["adls"]]
    status = [a["status"] for a in s["adls"]]
    assert "feasible" in status and "infeasible" in status, status
    assert status == sorted(status, key=lambda x: x != "feasible"), "feasible ADLs come first"
    buttons = page.eval_on_selector_all("#adl-list [data-adl]", "els => els.map(e => e.dataset.adl)")
    assert buttons == [i for i, st in zip(ids, status) if st == "feasible"]
    reasons = page.eval_on_selector_all("#infeasible-list .why", "els => els.map(e => e.textContent)")
    assert len(reasons) == status.count("infeasible")
    for r in reasons:  # plain words: no body ids, no millimetres, no codes
        assert r and "_" not in r and " mm" not in r and r[0].isupper() and r.endswith("."), r
    # each is its ADL's verdict in words (hold_heavy: 10 lb is over the arm's rating)
    assert reasons == [a["reason_text"] for a in s["adls"] if a["status"] == "infeasible"], reasons
    assert {a["id"]: a.get("reason_code") for a in s["adls"] if a["status"] == "infeasible"}.get("hold_heavy") == "payload_limit"
    # the infeasible ones are not buttons: switch users never scan through them
    assert page.locator("#infeasible-list button").count() == 0
    assert page.locator("#stop-btn").is_visible()
    shot(page, "01-choose")
    assert audit(page, "choose") == []


def test_pointer_flow_preview_execute_done_and_back_to_rest(page, rig):
    target = shortest(rig)
    open_ui(page, rig)
    seen = {}

    def drive():
        page.click(f"[data-adl={target}]")
        wait_screen(page, "screen-preview")
        page.wait_for_selector("#pv-svg-top polyline.path")
        if "preview" not in seen:
            seen["preview"] = True
            for view in ("top", "side"):
                assert page.locator(f"#pv-svg-{view} polygon").count() > 10
                n = page.eval_on_selector(f"#pv-svg-{view} polyline.path", "e => e.points.numberOfItems")
                assert n > 10
            assert "seconds" in page.inner_text("#preview-duration")
            assert page.locator("#preview-steps li").count() >= 1
            shot(page, "02-preview")
            assert audit(page, "preview") == []
        page.click("#go-btn")
        wait_screen(page, "screen-executing")
        if "moving" not in seen:
            moving_fraction(rig, 0.2)
            if rig.state()["phase"] == "executing":
                seen["moving"] = True
                shot(page, "03-moving")
        return result(page, rig)

    res = with_retries(rig, page, drive)
    assert res["event"] == "done", res
    assert page.inner_text("#h-finished") == "Done"
    # the simulated arm reached the plan's goal
    plan_id = rig.state()["execution"]["plan_id"]
    goal = np.array(rig.client.fetch(plan_id)["q"][-1])
    wait_for(lambda: np.abs(rig.arm_q() - goal).max() < 0.01, 10, "arm at the goal")
    shot(page, "04-done")
    assert audit(page, "done") == []
    # back to rest, through the same preview -> confirm flow
    page.click("#screen-finished [data-action=rest]")
    wait_screen(page, "screen-preview")
    page.wait_for_selector("#pv-svg-side polyline.path")
    t_from = time.monotonic()
    page.click("#go-btn")
    res = result(page, rig)
    if res["event"] == "done":
        wait_for(lambda: np.abs(rig.arm_q() - np.array([0.0, -0.5, -1.0, 0.0, 1.5, 0.0])).max() < 0.01, 10, "arm at rest")
    else:  # not retried (the flow above was checked), but only a measured stall may explain it
        retry_on_stall([], rig.rec, t_from, res, "back to rest")


def test_stop_during_motion_brings_the_simulated_arm_to_rest(page, rig):
    target = longest_below(rig)
    open_ui(page, rig)
    info = {}

    def drive():
        page.click(f"[data-adl={target}]")
        wait_screen(page, "screen-preview")
        page.click("#go-btn")
        wait_screen(page, "screen-executing")
        moving_fraction(rig, 0.15)
        if rig.state()["phase"] != "executing":
            return result(page, rig)
        info["eid"] = rig.state()["execution"]["execution_id"]
        if "audited" not in info:
            info["audited"] = True
            assert audit(page, "moving") == []
        page.click("#stop-btn")
        return result(page, rig)

    res = with_retries(rig, page, drive)
    assert res["event"] == "stopped", res
    assert page.inner_text("#h-finished") == "Stopped"
    # the arm's own reported velocity (adl/xarm6/state) reaches zero
    wait_for(lambda: rig.arm_speed() < 2e-3, 15, "simulated arm at rest")
    shot(page, "05-stopped")
    # what the arm was sent: a jerk-limited stop within the limits, ending at rest, before the goal
    sp = rig.rec.setpoints(info["eid"])
    q = np.array([s[2] for s in sp])
    qd = np.array([s[3] for s in sp])
    qdd = np.array([s[4] for s in sp])
    plan = rig.client.fetch(rig.state()["execution"]["plan_id"])
    assert len(sp) < len(plan["q"])
    assert np.all(q >= np.array(LIM.lower) - 1e-9) and np.all(q <= np.array(LIM.upper) + 1e-9)
    assert np.all(np.abs(qd) <= np.array(LIM.velocity) + 1e-9)
    assert np.all(np.abs(qdd) <= np.array(LIM.acceleration) * 1.01)
    assert np.abs(qd[-1]).max() < 1e-6
    # and the arm really moved no further than the stop: it did not reach the goal
    assert np.abs(rig.arm_q() - np.array(plan["q"][-1])).max() > 0.01


def _tab_to(page, selector: str, limit: int = 60) -> None:
    for _ in range(limit):
        if page.evaluate(f"document.activeElement && document.activeElement.matches({selector!r})"):
            return
        page.keyboard.press("Tab")
    raise AssertionError(f"Tab never reached {selector}")


def test_whole_flow_by_keyboard_only_and_escape_stops(page, rig):
    target = shortest(rig)
    open_ui(page, rig)

    def drive():
        page.evaluate("document.activeElement && document.activeElement.blur()")
        _tab_to(page, f"[data-adl={target}]")
        ring = page.evaluate("(() => { const s = getComputedStyle(document.activeElement); "
                             "return [s.outlineStyle, parseFloat(s.outlineWidth)]; })()")
        assert ring[0] != "none" and ring[1] >= 3, f"focus must be visible: {ring}"
        page.keyboard.press("Enter")
        wait_screen(page, "screen-preview")
        _tab_to(page, "#go-btn")
        page.keyboard.press("Enter")
        wait_screen(page, "screen-executing")
        assert page.evaluate("document.activeElement.id") == "stop-btn"  # Enter or Space now stops
        return result(page, rig)

    res = with_retries(rig, page, drive)
    assert res["event"] == "done", res
    # Esc is STOP, from anywhere on the page
    _tab_to(page, "#screen-finished [data-action=rest]")
    page.keyboard.press("Enter")
    wait_screen(page, "screen-preview")
    _tab_to(page, "#go-btn")
    page.keyboard.press("Enter")
    wait_screen(page, "screen-executing")
    moving_fraction(rig, 0.05, timeout=20)
    if rig.state()["phase"] == "executing":
        page.keyboard.press("Escape")
        res = result(page, rig)
        assert res["event"] in ("stopped", "done"), res  # a short motion may finish first
        wait_for(lambda: rig.arm_speed() < 2e-3, 15, "arm at rest")


def test_whole_flow_by_two_switch_scanning(page, rig):
    target = shortest(rig)
    open_ui(page, rig, "reset=1&scan=step")

    def current():
        return page.evaluate("(() => { const e = document.querySelector('.scan-current'); "
                             "return e ? (e.dataset.adl || e.id || e.dataset.action) : null; })()")

    def step_to(name: str, limit: int = 60):
        for _ in range(limit):
            if current() == name:
                return
            page.keyboard.press(" ")  # switch 1: step
        raise AssertionError(f"scanning never reached {name} (at {current()})")

    def drive():
        page.wait_for_function("document.querySelector('.scan-current') !== null")
        step_to(target)
        page.keyboard.press("Enter")  # switch 2: select
        wait_screen(page, "screen-preview")
        page.wait_for_selector("#pv-svg-top polyline.path")
        step_to("go-btn")
        shot(page, "06-scanning-preview")
        page.keyboard.press("Enter")
        wait_screen(page, "screen-executing")
        page.wait_for_function("document.querySelector('.scan-current') && "
                               "document.querySelector('.scan-current').id === 'stop-btn'")
        return result(page, rig)

    res = with_retries(rig, page, drive)
    assert res["event"] == "done", res


def test_auto_scan_one_switch_and_settings(page, rig):
    target = shortest(rig)
    open_ui(page, rig, "reset=1&scan=auto&scan_interval=1.0")
    seen = set()
    deadline = time.monotonic() + 60
    picked = None
    while time.monotonic() < deadline:
        cur = page.evaluate("(() => { const e = document.querySelector('.scan-current'); "
                            "return e ? (e.dataset.adl || e.id) : null; })()")
        seen.add(cur)
        if cur == target:
            page.keyboard.press("Enter")  # the single switch
            picked = page.evaluate("window.__adl.lastActivated")
            break
        time.sleep(0.05)
    assert len(seen - {None}) >= 2, f"the highlight moves by itself: {seen}"
    assert picked is not None, "auto-scan never highlighted the task"
    wait_for(lambda: rig.state()["phase"] in ("planning", "preview"), 30, "selection by the single switch")
    assert rig.state()["task"]["id"] == picked
    rig.back_to_choose()
    wait_screen(page, "screen-choose")
    # the settings screen: every setting is a button (scannable, dwell-able)
    page.goto(f"{rig.url}/?token={rig.token}&reset=1")
    page.click("#settings-btn")
    wait_screen(page, "settings")
    page.click("[data-set=dwell][data-value=on]")
    assert page.get_attribute("[data-set=dwell][data-value=on]", "aria-pressed") == "true"
    before = page.inner_text("#val-dwellTime")
    page.click("[data-step=dwellTime][data-delta='0.1']")
    assert page.inner_text("#val-dwellTime") != before
    page.click("[data-set=scan][data-value=step]")
    page.click("[data-set=scan][data-value=off]")
    shot(page, "07-settings")
    assert audit(page, "settings") == []
    page.click("[data-action=close-settings]")
    wait_screen(page, "screen-choose")
    assert page.evaluate("JSON.parse(localStorage.getItem('adl-ui')).dwell") == "on"


def test_dwell_click_for_eye_gaze(page, rig):
    target = shortest(rig)
    open_ui(page, rig, "reset=1&dwell=1&dwell_s=0.6")
    page.hover(f"[data-adl={target}]")
    page.wait_for_selector(f"[data-adl={target}].dwelling, #screen-choose[hidden]")  # the dwell bar fills
    wait_for(lambda: rig.state()["phase"] in ("planning", "preview"), 30, "dwell selects the task")
    wait_screen(page, "screen-preview")
    page.mouse.move(5, 5)
    page.hover("#screen-preview [data-action=back]")
    wait_screen(page, "screen-choose")


def test_closing_the_page_during_motion_stops_the_arm(browser_ctx, rig):
    rig.home()
    page = browser_ctx.new_page()
    target = longest_below(rig)
    open_ui(page, rig)
    early: list = []
    while True:
        t_from = time.monotonic()
        page.click(f"[data-adl={target}]")
        wait_screen(page, "screen-preview")
        page.click("#go-btn")
        wait_screen(page, "screen-executing")
        moving_fraction(rig, 0.1)
        if rig.state()["phase"] == "executing":
            break
        retry_on_stall(early, rig.rec, t_from, rig.state()["result"], "executing when the page is closed")
        rig.notes.append(f"close test retried once after a measured stall: {early}")
        rig.home()
        wait_screen(page, "screen-choose")
    page.close()  # the user's STOP button is gone: the app must stop the arm
    wait_for(lambda: rig.state()["phase"] == "finished", 20, "the app stops the execution")
    res = rig.state()["result"]
    assert res["event"] == "stopped" and res["heading"] == "Stopped for safety", res
    wait_for(lambda: rig.arm_speed() < 2e-3, 15, "simulated arm at rest")


def test_foreign_host_and_missing_token_refused_page_works_at_127_and_localhost(page, rig, artifacts):
    import httpx2

    # what a DNS-rebinding page would send: its own name as Host; and requests without the token
    with httpx2.Client(base_url=rig.url, timeout=30) as bare:
        assert bare.get("/", headers={"Host": "evil.example"}).status_code == 403
        assert bare.post("/api/select", content='{"adl": "table_pick"}',
                         headers={"Host": "evil.example", "X-ADL-UI-Token": rig.token}).status_code == 403
        assert bare.post("/api/select", content='{"adl": "table_pick"}').status_code == 403
        assert bare.post("/api/execute", content='{"plan_id": "x"}').status_code == 403
        assert bare.get("/").status_code == 403
    assert rig.state()["phase"] == "choose", "a refused request changed the state"
    # a page opened without the token (and without the cookie an earlier visit left) is refused; with
    # the printed URL it works, at both names
    page.context.clear_cookies()
    r = page.goto(f"{rig.url}/")
    assert r.status == 403
    port = rig.url.rsplit(":", 1)[1]
    for base in (rig.url, f"http://localhost:{port}"):
        page.goto(f"{base}/?token={rig.token}&reset=1")
        page.wait_for_selector("#screen-choose:not([hidden]) [data-adl]")
        shot(page, f"08-token-{'localhost' if 'localhost' in base else '127'}")
        # the page's own calls carry the token (cookie): selecting a task starts planning
        picked = shortest(rig)
        page.click(f"[data-adl={picked}]")
        wait_for(lambda: rig.state()["phase"] in ("planning", "preview"), 60, "selection from the page")
        assert rig.state()["task"]["id"] == picked
        wait_screen(page, "screen-preview")
        # the clearance to the user and to the surroundings, as two sentences
        lines = page.locator("#preview-clearance .clearance-line").all_inner_texts()
        assert len(lines) == 2 and "to you" in lines[0] and "wheelchair" in lines[1], lines
        page.locator("#preview-clearance").scroll_into_view_if_needed()
        shot(page, f"09-clearance-{'localhost' if 'localhost' in base else '127'}")
        rig.back_to_choose()
