"""What `make demo` executes and what it only shows (issues 16 and 17), its report's words, and how
it says which way the planner went. The catalog and the plans are the real ones; the whole demo
run (about 110 s of real-time motion) is measured by hand, not here."""

from clients.demo import DEMO_ORDER, DEMO_REQUESTS, PLANNED_ONLY, AdlOutcome, _route, write_report
from planner.adl_catalog import ADL_TASKS, EXTRA_TASKS, PAPER_FEASIBLE, get_task
from tests.planner.test_constrained_path import ahead  # noqa: F401 - fixture: the oven whose swing needs a turn


def test_the_demo_executes_every_paper_adl_and_issue_16s_and_plans_the_rest_only():
    """door, feed, phone and hold_heavy (at 2 kg) execute, as does every ADL the paper achieved; only
    the kinematics-only ones (which carry their caveat) and the drawer beside Table 1 are planned
    without executing; every Table 1 ADL is in exactly one of the two."""
    ids = {t.id for t in ADL_TASKS}
    assert set(DEMO_ORDER) | set(PLANNED_ONLY) == ids | {"drawer_open"}
    assert not set(DEMO_ORDER) & set(PLANNED_ONLY) and len(DEMO_ORDER) == len(set(DEMO_ORDER))
    assert {"door_open", "feed", "phone_ear", "hold_heavy"} <= set(DEMO_ORDER)
    assert {t.id for t in ADL_TASKS if t.paper_verdict == PAPER_FEASIBLE} <= set(DEMO_ORDER)
    assert DEMO_REQUESTS["hold_heavy"] == {"payload_kg": 2.0}
    for adl in PLANNED_ONLY:
        task = get_task(adl)
        assert task.caveat or task in EXTRA_TASKS, adl


def test_the_report_says_plainly_what_was_not_executed_the_load_and_the_planners_choices(tmp_path):
    outs = [AdlOutcome("hold_medicine", 4, "Holding medicine", "not achieved", True, "ok", duration_s=5.1,
                       caveat="kinematics only: ...", not_executed=PLANNED_ONLY["hold_medicine"]),
            AdlOutcome("door_open", 6, "Opening/closing an oven/refrigerator", "achieved", True, "ok", duration_s=15.7,
                       executed="done", route="open the oven door 70 deg: grasp turn +0..+12 deg"),
            AdlOutcome("hold_heavy", 10, "Holding objects (up to 10 lbs)", "not achieved", True, "ok", duration_s=7.9,
                       executed="done", payload_kg=2.0)]
    text = write_report(tmp_path, outs).read_text()
    row = next(line for line in text.splitlines() if line.startswith("| 4 | hold_medicine"))
    assert "planned only" in row
    assert "Planned and verified from HOME, not executed" in text and PLANNED_ONLY["hold_medicine"] in text
    assert "2 kg load" in text and "payload_limit" in text
    assert "grasp turn +0..+12 deg" in text


def test_the_demo_line_names_the_turn_the_planner_let_the_grasp_take(ahead):
    """From a real plan whose swing needed the grasp to turn about the handle (the oven further ahead)."""
    *_, res = ahead
    route = _route(res.to_dict())
    assert "open the oven door 70 deg: grasp turn" in route and "close the oven door: grasp turn" in route


def test_a_free_move_that_ends_in_another_goal_candidate_is_named():
    doc = {"segments": [{"label": "move in front of the oven handle", "goal_candidate": 1, "n_goal_candidates": 6},
                        {"label": "grasp the oven handle"}]}
    assert _route(doc) == "move in front of the oven handle: goal candidate 2 of 6"
    assert _route({"segments": [{"label": "x", "goal_candidate": 0, "n_goal_candidates": 3}]}) == ""
    assert _route({}) == ""


def test_the_drawer_row_does_not_claim_the_papers_verdict(tmp_path):
    from clients.demo import NOT_IN_TABLE_1

    o = AdlOutcome("drawer_open", 6, "Opening/closing a drawer", NOT_IN_TABLE_1, True, "ok", duration_s=6.6,
                   not_executed=PLANNED_ONLY["drawer_open"])
    row = next(line for line in write_report(tmp_path, [o]).read_text().splitlines() if line.startswith("| 6 | drawer_open"))
    assert "| not in Table 1 |" in row and "achieved" not in row
