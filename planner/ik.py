"""Inverse kinematics of the xArm6: every solution of a flange pose, and a fast nearest-to-seed query.

The xArm6 is not a Pieper arm (joint 6 is offset 76 mm from the axes of joints 4 and 5, which
intersect at the wrist point W), so there is no closed form. But it is one scalar equation away
from one: for a given theta6 the wrist point and the joint-5 axis follow from the flange pose,

    W(theta6)  = p + R (-L5 cos theta6, L5 sin theta6, -L6)
    z5(theta6) = R (-sin theta6, -cos theta6, 0),

W fixes theta1..theta3 in closed form (two shoulder x two elbow branches: joints 2 and 3 are
parallel and there is no lateral offset), and joints 4-5 can then realise the orientation exactly
when the joint-4 axis z4 (= y3) is perpendicular to z5 (alpha4 = pi/2). So every solution is a
root of

    f(theta6) = y3(theta6) . z5(theta6)      on each of the four branches,

after which theta4 and theta5 are closed-form. We bracket roots on a uniform theta6 grid, catch
near-double roots from minima of |f| and the roots beside the reach edges on finer grids, polish
each with Illinois, and keep the solutions that reproduce the pose (docs/MODEL.md gives the
derivation), in one compiled call (``planner.kernels.ik.enumerate_solutions``). Equivalent turns (+-2pi on J1, J4, J6)
within the limits are reported with each distinct solution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


from .kernels import ik as kernel
from .kinematics import Kinematics
from .robot_model import L2, RobotModel

_D = kernel.D  # elbow -> wrist distance
_TWO_PI = 2.0 * math.pi

POSITION_TOL_M = 1e-5  # 0.01 mm
ROTATION_TOL_RAD = math.radians(0.01)
LOCAL_MAX_JUMP_RAD = 0.5  # solve_local: a joint landing this far from the seed is another solution
NEWTON_ITERS = 12


@dataclass(frozen=True)
class IKSolution:
    q: np.ndarray  # canonical representative within limits
    branch: tuple[int, int]  # (shoulder 0/1, elbow +1/-1)
    equivalents: tuple[np.ndarray, ...] = field(default=())  # every 2pi-shifted copy within limits, q included

    def to_list(self) -> list[float]:
        return [float(v) for v in self.q]


@dataclass(frozen=True)
class IKResult:
    solutions: tuple[IKSolution, ...]
    reason: str = "ok"  # ok | unreachable | orientation_unreachable | joint_limits
    detail: str = ""
    facts: dict = field(default_factory=dict)  # unreachable: out_of_reach_m (m), reach_side ("too far" / "too close")

    @property
    def ok(self) -> bool:
        return bool(self.solutions)


class InverseKinematics:
    """IK for flange poses (or TCP poses via ``tcp_to_flange``) on a shared RobotModel."""

    def __init__(self, robot: RobotModel | None = None, samples: int = 360):
        self.robot = robot or RobotModel.default()
        self.kin = Kinematics(self.robot)
        self.lower = np.asarray(self.robot.limits.lower)
        self.upper = np.asarray(self.robot.limits.upper)
        self.samples = samples
        self._tcp_inv = np.linalg.inv(self.robot.tcp_offset)

    def tcp_to_flange(self, T_tcp: np.ndarray) -> np.ndarray:
        return T_tcp @ self._tcp_inv

    # -- all solutions ---------------------------------------------------------------------------
    def solve_all(self, T_flange: np.ndarray) -> IKResult:
        T = np.ascontiguousarray(T_flange, dtype=float)
        status, Q, branches = self._enumerate(T)
        if status == kernel.ENUM_UNREACHABLE:
            return IKResult((), "unreachable", *self._reach(T))
        if status == kernel.ENUM_NO_BRACKET:
            return IKResult((), "orientation_unreachable", "the wrist point is reachable but no joint-6 angle lets joints 4 and 5 reach the orientation; change the tool orientation")
        if status == kernel.ENUM_NO_EXACT:
            return IKResult((), "orientation_unreachable", "no exact solution reproduces the requested orientation")
        sols = []
        limited: list[str] = []
        for q, b in zip(Q, branches):
            eq = self._equivalents(q)
            if eq:
                sols.append(IKSolution(eq[0], (int(b >= 2), 1 if b % 2 == 0 else -1), tuple(eq)))
            else:
                limited.append(_limit_text(q, self.lower, self.upper))
        if not sols:
            return IKResult((), "joint_limits", f"{len(Q)} exact solution(s) exist but all violate joint limits: " + "; ".join(limited[:4]))
        return IKResult(tuple(sols))

    def _enumerate(self, T: np.ndarray):
        """(status, distinct exact solutions (K, 6) in [-pi, pi), their branches): the compiled enumeration."""
        return kernel.enumerate_solutions(T, self.samples, self.kin.fixed_placements, POSITION_TOL_M, ROTATION_TOL_RAD)

    def _reach(self, T) -> tuple[str, dict]:
        """(message, facts) of a wrist point out of reach: how far (m) and on which side."""
        K, _, _, M = kernel.shoulder_distance_range(T)
        near, far = math.sqrt(max(0.0, K - M)), math.sqrt(K + M)
        if near > L2 + _D:
            out = near - L2 - _D
            return (f"out of reach: the wrist point is {out * 1000:.1f} mm beyond the arm's reach "
                    f"({(L2 + _D) * 1000:.0f} mm from the shoulder); move the goal closer",
                    {"out_of_reach_m": round(out, 4), "reach_side": "too far"})
        out = _D - L2 - far
        return (f"out of reach: the wrist point is {out * 1000:.1f} mm too close to the shoulder; "
                "move the goal away from the base", {"out_of_reach_m": round(out, 4), "reach_side": "too close"})

    def _equivalents(self, q: np.ndarray) -> list[np.ndarray]:
        """Every 2pi-shifted copy of q within limits, canonical (smallest |q| on wide joints) first."""
        options = []
        for j in range(6):
            # any joint may need a shift (J3 spans -225..+11 deg); wide joints may have two copies
            vals = [q[j] + k * _TWO_PI for k in (-2, -1, 0, 1, 2)]
            vals = [v for v in vals if self.lower[j] - 1e-9 <= v <= self.upper[j] + 1e-9]
            if not vals:
                return []
            options.append(sorted(vals, key=abs))
        out = [np.array([o[0] for o in options])]
        for j in range(6):
            for v in options[j][1:]:
                extra = []
                for base in out:
                    alt = base.copy()
                    alt[j] = v
                    extra.append(alt)
                out.extend(extra)
        return out

    # -- near a seed -----------------------------------------------------------------------------
    def solve_local(self, T_flange: np.ndarray, seed) -> np.ndarray | None:
        """The solution the seed's own branch leads to (Newton on f from the seed's theta6).

        The continuation used along Cartesian paths: microseconds, no enumeration. It is the
        nearest solution in all but near-singular cases (where two solutions lie close together);
        ``solve_nearest`` is exact. Falls back to ``solve_nearest`` when Newton fails or lands more
        than 0.5 rad from the seed on some joint.
        """
        T = np.asarray(T_flange, dtype=float)
        seed = np.asarray(seed, dtype=float)
        q = self._local(T, seed)
        return q if q is not None else self.solve_nearest(T, seed)

    def _local(self, T: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        found, q = kernel.local_solve(np.ascontiguousarray(T), np.ascontiguousarray(seed), self.lower, self.upper,
                                      self.kin.fixed_placements, LOCAL_MAX_JUMP_RAD, POSITION_TOL_M, ROTATION_TOL_RAD,
                                      NEWTON_ITERS)
        return q if found else None

    def solve_nearest(self, T_flange: np.ndarray, seed) -> np.ndarray | None:
        """The solution closest to ``seed`` in max-norm over joints (best turn per joint), exactly:
        all solutions are enumerated. None when the pose has no solution within limits."""
        return self._nearest(self._enumerate(np.ascontiguousarray(T_flange, dtype=float))[1], seed)

    def nearest_of(self, solutions, seed) -> np.ndarray | None:
        """Of already enumerated ``solutions`` (IKSolution), the one ``solve_nearest`` picks for ``seed``."""
        return self._nearest(np.array([s.q for s in solutions], dtype=float).reshape(-1, 6), seed)

    def _nearest(self, Q: np.ndarray, seed) -> np.ndarray | None:
        found, q = kernel.nearest_solution(Q, np.ascontiguousarray(seed, dtype=float), self.lower, self.upper)
        return q if found else None

    def nearest_turns(self, q: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """q shifted by 2pi per joint to lie nearest the seed within limits (None if impossible)."""
        q = np.array(q, dtype=float)
        return q if kernel.nearest_turns(q, np.asarray(seed, dtype=float), self.lower, self.upper) else None


def _limit_text(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> str:
    bad = [f"J{j + 1}={math.degrees(q[j]):.1f} deg outside [{math.degrees(lo[j]):.0f}, {math.degrees(hi[j]):.0f}]"
           for j in range(6) if not (lo[j] - 1e-9 <= q[j] <= hi[j] + 1e-9)]
    return ", ".join(bad)
