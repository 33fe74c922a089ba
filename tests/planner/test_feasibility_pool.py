"""The local feasibility pool on the one worker pool (planner/process_pool.py): goals go to the
workers the costliest first (by what the pool measured, else by the estimate), the verdicts are the
in-process ones whatever the order, and a pool whose planner cannot start answers every goal with
a structured internal_error instead of hanging."""

from __future__ import annotations

from planner.feasibility import FeasibilityPool, load_goal_set, run_feasibility
from planner.feasibility.runner import cost_estimate_ms, longest_first

JOINTS = [[0.05 * k, -0.5, -1.0, 0.0, 1.5, 0.0] for k in range(4)]
PLAN_SET = {"name": "order", "goals": [{"id": f"j{k}", "joints": q} for k, q in enumerate(JOINTS)]}


def _strip(results):
    return [{k: v for k, v in r.items() if k not in ("ms", "planning_ms")} for r in results]


def test_longest_first_orders_by_measured_then_estimated_cost():
    jobs = list(load_goal_set(None).jobs)  # Table 1
    by_id = {j.id: j for j in jobs}
    order = [j.id for j in longest_first(jobs)]
    assert order.index("door_open") < order.index("phone_ear") and order.index("pen_draw") < order.index("ground_pick")
    est = [cost_estimate_ms(j) for j in longest_first(jobs)]
    assert est == sorted(est, reverse=True)
    measured = {by_id["phone_ear"].key: 900.0, by_id["door_open"].key: 1.0}
    order = [j.id for j in longest_first(jobs, measured)]
    assert order[0] == "phone_ear" and order[-1] == "door_open"
    assert sorted(order) == sorted(j.id for j in jobs)  # every job once


def test_a_one_worker_pool_judges_the_costliest_first_with_the_in_process_verdicts():
    jobs = load_goal_set(PLAN_SET).jobs
    answered = []
    with FeasibilityPool(1) as pool:
        pool.warm()
        pool.measured_ms.update({j.key: float(k) for k, j in enumerate(jobs)})  # the last goal "costs" most
        doc = run_feasibility(PLAN_SET, pool=pool, on_result=lambda r: answered.append(r["id"]))
        assert set(pool.measured_ms) == {j.key for j in jobs}  # and it measured them for the next batch
    assert answered == ["j3", "j2", "j1", "j0"]
    assert [r["id"] for r in doc["results"]] == ["j0", "j1", "j2", "j3"]  # the reply keeps goal order
    assert _strip(doc["results"]) == _strip(run_feasibility(PLAN_SET)["results"])


def test_a_pool_whose_planner_cannot_start_answers_every_goal():
    from tests.planner.feasibility_helpers import BrokenPlanner

    goals = {"name": "broken", "mode": "reach", "goals": [{"id": f"g{k}", "joints": q} for k, q in enumerate(JOINTS)]}
    with FeasibilityPool(2, planner_factory=BrokenPlanner) as pool:
        doc = run_feasibility(goals, pool=pool)
    assert [r["id"] for r in doc["results"]] == ["g0", "g1", "g2", "g3"]
    for r in doc["results"]:
        assert (r["feasible"], r["reason"], r["engine_error"]) == (False, "internal_error", "planner_unavailable")
        assert "ompl" in r["detail"]


def test_a_worker_that_dies_while_starting_is_retried_with_a_back_off_and_reported():
    from tests.planner.feasibility_helpers import DiesAtStart

    goals = {"name": "dies", "mode": "reach", "goals": [{"id": f"g{k}", "joints": q} for k, q in enumerate(JOINTS[:2])]}
    with FeasibilityPool(1, planner_factory=DiesAtStart) as pool:
        doc = run_feasibility(goals, pool=pool)
        assert pool.restarts <= 3  # a back-off between attempts, not a tight respawn loop
    for r in doc["results"]:
        assert (r["reason"], r["engine_error"]) == ("internal_error", "planner_unavailable")
        assert "exited with code 3 while starting" in r["detail"]
