"""The page's words: plain task titles with the paper's as the second line, the clearance to the user
apart from the surroundings, and the caregiver's detail as a small table with units."""

from __future__ import annotations

import math

import numpy as np
import pytest

from clients.ui.app import Backend
from clients.ui.preview import build_preview, user_clearance_m
from clients.ui.words import PLAIN_TITLES, clearance_lines, detail_rows
from planner.adl_catalog import catalog_document


def test_every_adl_has_a_plain_title_and_keeps_the_papers():
    cat = catalog_document()["adls"]
    assert set(PLAIN_TITLES) == {a["id"] for a in cat}
    b = Backend(client_factory=lambda: None, catalog=cat)
    for a in b.snapshot()["adls"]:
        paper = next(c["title"] for c in cat if c["id"] == a["id"])
        assert a["paper_title"] == paper and a["title"] == PLAIN_TITLES[a["id"]] != paper
        assert "/" not in a["title"] and a["title"][0].isupper()


def test_clearance_sentences_separate_the_user_from_the_surroundings():
    user, anything = clearance_lines(12.34, 0.6)
    assert "you" in user and "12 cm" in user and "wheelchair" not in user
    assert "wheelchair" in anything and "6 mm" in anything and "you:" not in anything
    assert clearance_lines(None, None) == []


def test_caregiver_detail_is_a_table_with_units():
    rows = dict(detail_rows("payload_limit", {"payload_kg": 4.54, "clearance_m": -0.047, "joint_rad": math.pi / 2,
                                               "segment": "lift block_on_table", "pairs": ["phone - head"],
                                               "fix": "lighten it"}))
    assert rows["reason"] == "payload_limit"
    assert rows["payload"] == "4.54 kg" and rows["clearance"] == "-47 mm" and rows["joint"] == "90.0°"
    assert rows["segment"] == "lift block_on_table" and rows["pairs"] == "phone - head"
    assert "fix" not in rows


@pytest.fixture(scope="module")
def table_plan():
    from planner.api import Planner

    res = Planner().plan(adl="table_pick", seed=1)
    assert res.ok
    return res


def test_user_clearance_is_over_every_setpoint_and_not_below_the_plans(table_plan):
    """The plan's min clearance is over everything (verified on every setpoint): the user's alone is
    not below it; and where the full scene's closest pair is a user body, it is that value."""
    from planner.collision import CollisionChecker

    traj, summary = table_plan.trajectory(), table_plan.to_dict()
    Q, t = np.asarray(traj["q"]), np.asarray(traj["t"])
    to_user = user_clearance_m(traj["scene"], traj, np.arange(len(Q)))
    assert to_user >= summary["min_clearance_m"] - 1e-9
    full = CollisionChecker(traj["scene"])
    first = traj["segments"][0]  # "move in front of the cup": no contact allowed, nothing carried
    assert not first["attached"]
    sel = np.flatnonzero((t >= first["t_start"]) & (t <= first["t_end"]))
    value, _, pair = full.min_clearance(Q[sel])
    user_bodies = {b.name for b in full.scene.bodies if b.group == "user"}
    assert set(pair) & user_bodies, f"this plan's closest pair {pair} is expected to be the user's (the oracle case)"
    assert to_user <= value + 1e-9  # the user's bodies are part of the full scene
    assert to_user == pytest.approx(summary["min_clearance_m"], abs=1e-9)  # the hand is the closest of all
    # subsampling can only miss the minimum, never go below it
    assert user_clearance_m(traj["scene"], traj, np.arange(0, len(Q), 25)) >= to_user - 1e-12
    pv = build_preview(traj, summary, "Move the cup on the table")
    assert pv["user_clearance_cm"] == pytest.approx(to_user * 100, abs=0.05)
    assert len(pv["clearance_text"]) == 2 and "you" in pv["clearance_text"][0]


def test_the_carried_object_counts_toward_the_user_clearance():
    """A segment that carries the cup: the cup's copy moves with the gripper, so the clearance to the user
    with it is not larger than without it."""
    from planner.api import Planner

    res = Planner().plan(adl="ground_pick", seed=1)
    assert res.ok
    traj = res.trajectory()
    carried = [sg for sg in traj["segments"] if sg["attached"]]
    assert carried, "ground_pick carries the bottle"
    bare = {**traj, "segments": [{**sg, "attached": None} for sg in traj["segments"]]}
    idx = np.arange(len(traj["q"]))
    assert user_clearance_m(traj["scene"], traj, idx) <= user_clearance_m(traj["scene"], bare, idx) + 1e-12
