"""The Planner's per-ADL caches (planner/api.py) change nothing a plan says: a cached compiled task
is what ``compile_task`` itself gives for that task, scene, start and payload (the oracle: a direct
call of the task compiler), the plan of a cached task is the plan a fresh Planner makes on the same
seed, a different start or payload is compiled anew, the cache is bounded, and what it shares is
read-only. An ADL request builds only the ADL's own scene, not the Planner's default one."""

from __future__ import annotations

import numpy as np
import pytest

import planner.api as api
from core.arm import HOME
from planner.adl_catalog import get_task
from planner.api import Planner
from planner.task_compiler import compile_task, task_facts


@pytest.fixture(scope="module")
def planner():
    return Planner()


def _same_goals(got, want):
    assert [g.label for g in got] == [g.label for g in want]
    for a, b in zip(got, want):
        assert (a.kind, a.payload_kg, a.attached, a.allow) == (b.kind, b.payload_kg, b.attached, b.allow)
        for x, y in ((a.tcp_pose, b.tcp_pose), (a.joints, b.joints)):
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
        assert len(a.poses) == len(b.poses)
        for x, y in zip(a.poses, b.poses):
            np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("adl, start, payload", [
    ("door_open", None, None), ("table_pick", None, None), ("table_pick", [0.3, -0.2, -0.9, 0.1, 1.2, 0.0], None),
    ("table_pick", None, 0.4),
])
def test_a_cached_task_is_what_the_compiler_gives(planner, adl, start, payload):
    req = {"adl": adl, **({"start": start} if start else {}), **({"payload_kg": payload} if payload is not None else {})}
    first = planner.request_goals(req)
    again = planner.request_goals(req)
    assert again.segments is first.segments  # the second reading is the cached one
    task = get_task(adl)
    world = planner.pipeline(task.scene).checker.scene
    tcp = planner.kin.tcp(np.array(start if start else HOME, float))
    _same_goals(again.segments, compile_task(task, world, tcp, payload_override=payload, robot=planner.robot))
    assert again.task_facts == task_facts(task, world, tcp, planner.robot)
    for g in again.segments:
        for a in (g.tcp_pose, g.joints, *g.poses):
            if isinstance(a, np.ndarray):
                assert not a.flags.writeable


def test_the_plan_of_a_cached_task_is_a_fresh_planners_plan(planner):
    req = {"adl": "table_pick", "seed": 3}
    planner.plan(req)
    cached = planner.plan(req)
    fresh = Planner().plan(req)
    assert cached.ok and fresh.ok
    assert cached.plan_id == fresh.plan_id and cached.task_facts == fresh.task_facts
    np.testing.assert_array_equal(cached.stream.q, fresh.stream.q)
    np.testing.assert_array_equal(cached.stream.t, fresh.stream.t)


def test_the_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(api, "MAX_COMPILED_TASKS", 2)
    p = Planner()
    starts = [[0.1 * k, -0.4, -1.0, 0.0, 1.4, 0.0] for k in range(4)]
    for s in starts:
        p.request_goals({"adl": "table_pick", "start": s})
    assert len(p._tasks) == 2
    # the newest two are kept: asking again for the last start reuses it
    last = p.request_goals({"adl": "table_pick", "start": starts[-1]})
    assert p.request_goals({"adl": "table_pick", "start": starts[-1]}).segments is last.segments


def test_an_adl_request_builds_only_its_own_scene():
    p = Planner(scene="default")
    goals = p.request_goals({"adl": "table_pick"})
    assert goals.scene == "table"
    assert set(p._pipelines) == {"table"}


def test_prepare_builds_what_the_first_plan_needs(planner):
    p = Planner().prepare(["table_pick"])
    goals = p.request_goals({"adl": "table_pick"})
    n_variants = len(goals.pipeline._variants)
    for g in goals.segments:
        goals.pipeline.segment_checker(g)
    assert len(goals.pipeline._variants) == n_variants  # nothing left to build at the first plan
    prepared, plain = p.plan({"adl": "table_pick", "seed": 0}), planner.plan({"adl": "table_pick", "seed": 0})
    assert prepared.ok and plain.ok
    np.testing.assert_array_equal(prepared.stream.q, plain.stream.q)
