"""Goal resolution: a pose or joint goal -> collision-free IK candidates, ordered by a cost.

Cost of a candidate q for a move from ``start`` (lower is better):

    cost(q) = sum_j w_j |q_j - start_j|  -  CLEARANCE_BONUS * min(clearance(q), 0.10 m)

with w = (1.0, 1.0, 0.8, 0.4, 0.3, 0.2): the proximal joints move the most mass and sweep the
largest volume near the user, so they count most; among equally short moves the one farther
from obstacles wins. Each IK solution is taken at the 2pi turn of J1/J4/J6 nearest the start.
Candidates that violate limits or collide are dropped with their reasons kept, so an empty
result explains itself (every solution collides with X, or violates limit Y).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.arrays import freeze_arrays
from core.errors import Infeasible

from .ik import InverseKinematics

JOINT_WEIGHTS = np.array([1.0, 1.0, 0.8, 0.4, 0.3, 0.2])
CLEARANCE_BONUS = 2.0
MAX_CANDIDATES = 8


@dataclass(frozen=True)
class GoalCandidates:
    """Collision-free goal configurations, best first, and why the others were dropped."""

    configurations: tuple[np.ndarray, ...]
    costs: tuple[float, ...]
    rejected: tuple[str, ...] = field(default=())
    n_ik_solutions: int = 0

    def __post_init__(self):
        freeze_arrays(self)  # read-only: a frozen result is not changed through its arrays

    @property
    def best(self) -> np.ndarray:
        return self.configurations[0]


def resolve_pose(ik: InverseKinematics, checker, T_tcp: np.ndarray, start: np.ndarray, what: str = "goal") -> GoalCandidates:
    """All IK solutions of a TCP pose (base frame), filtered by limits and collision, ordered by cost."""
    res = ik.solve_all(ik.tcp_to_flange(T_tcp))
    if not res.ok:
        raise Infeasible(f"{what}: {res.detail}", code="unreachable" if res.reason == "orientation_unreachable" else res.reason,
                         ik_reason=res.reason, **res.facts)
    qs = []
    for s in res.solutions:
        q = ik.nearest_turns(s.q, start)
        qs.append(q if q is not None else s.q)
    return rank_configurations(checker, qs, start, what, n_ik=len(res.solutions))


def rank_configurations(checker, qs, start: np.ndarray, what: str = "goal", n_ik: int = 0) -> GoalCandidates:
    kept, costs, rejected, worst = [], [], [], None
    if hasattr(checker, "check_many") and len(qs):
        reps = checker.check_many(np.asarray(qs, dtype=float))  # one batched pass for all candidates
    else:
        reps = [checker.check(q) for q in qs]
    for q, rep in zip(qs, reps):
        if rep.collision:
            rejected.append(f"{' - '.join(rep.closest)} ({rep.min_clearance_m * 1000:.0f} mm clearance)")
            if worst is None or rep.min_clearance_m > worst.min_clearance_m:
                worst = rep  # the least bad solution names what is in the way
            continue
        c = float(np.sum(JOINT_WEIGHTS * np.abs(q - start))) - CLEARANCE_BONUS * min(rep.min_clearance_m, 0.10)
        kept.append(q)
        costs.append(c)
    if not kept:
        pairs = sorted(set(rejected))
        raise Infeasible(f"{what}: every one of the {len(qs)} IK solutions collides or violates a safety margin: "
                         + "; ".join(pairs[:4]), code="collision", pairs=pairs[:8], bodies=list(worst.closest),
                         clearance_mm=round(worst.min_clearance_m * 1000, 1))
    order = np.argsort(costs)[:MAX_CANDIDATES]
    return GoalCandidates(tuple(kept[i] for i in order), tuple(costs[i] for i in order), tuple(rejected), n_ik or len(qs))
