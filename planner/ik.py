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
near-double roots from minima of |f|, polish with vectorized Newton, and keep the solutions that
reproduce the pose (docs/MODEL.md gives the derivation). Equivalent turns (+-2pi on J1, J4, J6)
within the limits are reported with each distinct solution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import Infeasible
from .kinematics import Kinematics
from .poses import pose_error
from .robot_model import L1, L2, L3, L4, L5, L6, THETA2_OFFSET, THETA3_OFFSET, RobotModel

_D = math.hypot(L3, L4)  # elbow -> wrist distance
_BETA = math.atan2(L4, L3)
_TWO_PI = 2.0 * math.pi

POSITION_TOL_M = 1e-5  # 0.01 mm
ROTATION_TOL_RAD = math.radians(0.01)
WIDE_JOINTS = (0, 3, 5)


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
        self._grid = np.linspace(-math.pi, math.pi, samples, endpoint=False)
        self._tcp_inv = np.linalg.inv(self.robot.tcp_offset)

    def tcp_to_flange(self, T_tcp: np.ndarray) -> np.ndarray:
        return T_tcp @ self._tcp_inv

    # -- the scalar equation ------------------------------------------------------------------
    @staticmethod
    def _branch_eval(T: np.ndarray, th6: np.ndarray, shoulder: np.ndarray, elbow: np.ndarray):
        """f and theta1..3 (phi2 = theta2 + offset, Phi = phi2 + phi3) for arrays of (theta6, branch)."""
        R, p = T[:3, :3], T[:3, 3]
        c6, s6 = np.cos(th6), np.sin(th6)
        W = p[:, None] + R @ np.vstack([-L5 * c6, L5 * s6, np.full_like(th6, -L6)])
        z5 = R @ np.vstack([-s6, -c6, np.zeros_like(th6)])
        rho = np.hypot(W[0], W[1])
        th1 = np.arctan2(W[1], W[0]) + shoulder * math.pi
        x1 = np.where(shoulder == 1, -rho, rho)
        z1 = W[2] - L1
        px, py = x1, -z1  # the wrist point in frame 2's plane
        c = (px * px + py * py - L2 * L2 - _D * _D) / (2.0 * L2 * _D)
        valid = np.abs(c) <= 1.0
        gamma = elbow * np.arccos(np.clip(c, -1.0, 1.0))
        phi2 = np.arctan2(py, px) - np.arctan2(_D * np.sin(gamma), L2 + _D * np.cos(gamma))
        Phi = phi2 + gamma - _BETA
        sP, cP = np.sin(Phi), np.cos(Phi)
        y3 = np.vstack([-sP * np.cos(th1), -sP * np.sin(th1), -cP])
        f = np.einsum("ij,ij->j", y3, z5)
        return f, valid, th1, phi2, Phi, c

    def _complete(self, T: np.ndarray, th6: np.ndarray, shoulder: np.ndarray, elbow: np.ndarray) -> np.ndarray:
        """Full joint vectors (K, 6) for roots theta6 on the given branches."""
        f, valid, th1, phi2, Phi, _ = self._branch_eval(T, th6, shoulder, elbow)
        phi3 = Phi - phi2
        q = np.empty((th6.size, 6))
        q[:, 0] = th1
        q[:, 1] = phi2 - THETA2_OFFSET
        q[:, 2] = phi3 - THETA3_OFFSET
        q[:, 5] = th6
        R = T[:3, :3]
        for k in range(th6.size):
            c1, s1 = math.cos(th1[k]), math.sin(th1[k])
            cP, sP = math.cos(Phi[k]), math.sin(Phi[k])
            # Rb = Rz(th1) RotX(-pi/2) Rz(Phi) RotX(-pi/2): the frame-4 rotation at theta4 = 0.
            R3 = np.array([[c1, -s1, 0.0], [s1, c1, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
                [[cP, -sP, 0.0], [0.0, 0.0, 1.0], [-sP, -cP, 0.0]]
            )
            Rb = R3 @ _ROTX_M90
            c6, s6 = math.cos(th6[k]), math.sin(th6[k])
            z5 = R @ np.array([-s6, -c6, 0.0])
            v = Rb.T @ (-z5)  # = (-sin th4, cos th4, 0)
            th4 = math.atan2(-v[0], v[1])
            c4, s4 = math.cos(th4), math.sin(th4)
            R4 = Rb @ np.array([[c4, -s4, 0.0], [s4, c4, 0.0], [0.0, 0.0, 1.0]])
            R5req = R @ np.array([[c6, s6, 0.0], [-s6, c6, 0.0], [0.0, 0.0, 1.0]]) @ _ROTX_P90
            M = (R4 @ _ROTX_P90).T @ R5req
            q[k, 3] = th4
            q[k, 4] = math.atan2(M[1, 0], M[0, 0])
        return q

    # -- all solutions ---------------------------------------------------------------------------
    def solve_all(self, T_flange: np.ndarray) -> IKResult:
        T = np.asarray(T_flange, dtype=float)
        n = self.samples
        th = np.tile(self._grid, 4)
        shoulder = np.repeat(np.array([0, 0, 1, 1]), n)
        elbow = np.repeat(np.array([1.0, -1.0, 1.0, -1.0]), n)
        f, valid, *_rest, c = self._branch_eval(T, th, shoulder, elbow)
        if not valid.any():
            over = float(np.min(np.abs(c)) - 1.0)
            return IKResult((), "unreachable", f"the wrist point is out of reach for every joint-6 angle (by {over * 2 * L2 * _D / (L2 + _D) * 1000:.1f} mm or more)")
        F = f.reshape(4, n)
        V = valid.reshape(4, n)
        Fn = np.roll(F, -1, axis=1)
        Vn = np.roll(V, -1, axis=1)
        both = V & Vn
        seeds_b, seeds_i = np.nonzero(both & (np.sign(F) != np.sign(Fn)))
        starts = self._grid[seeds_i] + (_TWO_PI / n) * (F[seeds_b, seeds_i] / (F[seeds_b, seeds_i] - Fn[seeds_b, seeds_i]))
        # near-double roots: local minima of |f| without a sign change
        A = np.abs(F)
        Ap, An = np.roll(A, 1, axis=1), np.roll(A, -1, axis=1)
        Vp = np.roll(V, 1, axis=1)
        mb, mi = np.nonzero(V & Vp & Vn & (A <= Ap) & (A <= An) & (A < 0.05))
        starts = np.concatenate([starts, self._grid[mi]])
        branch_idx = np.concatenate([seeds_b, mb])
        # branch-validity edges: the elbow branches meet where c = +-1; roots can sit right there
        eb, ei = np.nonzero(V & ~Vn)
        sb, si = np.nonzero(V & ~np.roll(V, 1, axis=1))
        starts = np.concatenate([starts, self._grid[ei], self._grid[si]])
        branch_idx = np.concatenate([branch_idx, eb, sb])
        if starts.size == 0:
            return IKResult((), "orientation_unreachable", "the wrist point is reachable but no joint-6 angle aligns joints 4 and 5 with the orientation")
        roots, rb = self._newton(T, starts, branch_idx)
        return self._collect(T, roots, rb)

    def _newton(self, T, th, b, iters: int = 8):
        shoulder = np.where(b >= 2, 1, 0)
        elbow = np.where(b % 2 == 0, 1.0, -1.0)
        h = 1e-7
        for _ in range(iters):
            f0, v0, *_ = self._branch_eval(T, th, shoulder, elbow)
            f1, v1, *_ = self._branch_eval(T, th + h, shoulder, elbow)
            d = (f1 - f0) / h
            step = np.where(np.abs(d) > 1e-12, f0 / np.where(d == 0, 1.0, d), 0.0)
            th = th - np.clip(step, -0.2, 0.2)
        f0, v0, *_ = self._branch_eval(T, th, shoulder, elbow)
        keep = v0 & (np.abs(f0) < 1e-9)
        return np.mod(th[keep] + math.pi, _TWO_PI) - math.pi, b[keep]

    def _collect(self, T: np.ndarray, th6: np.ndarray, b: np.ndarray) -> IKResult:
        if th6.size == 0:
            return IKResult((), "orientation_unreachable", "no joint-6 angle aligns joints 4 and 5 with the requested orientation")
        shoulder = np.where(b >= 2, 1, 0)
        elbow = np.where(b % 2 == 0, 1.0, -1.0)
        Q = self._complete(T, th6, shoulder, elbow)
        Q = np.mod(Q + math.pi, _TWO_PI) - math.pi
        # exactness check against FK (also drops spurious roots), then dedupe
        frames = self.kin.link_frames_batch(Q)[:, 5]
        good = []
        for k in range(Q.shape[0]):
            dp, dr = pose_error(frames[k], T)
            if dp < POSITION_TOL_M and dr < ROTATION_TOL_RAD:
                good.append(k)
        distinct: list[tuple[np.ndarray, tuple[int, int]]] = []
        for k in good:
            if all(_angdist(Q[k], d[0]) > 1e-6 for d in distinct):
                distinct.append((Q[k], (int(shoulder[k]), int(elbow[k]))))
        if not distinct:
            return IKResult((), "orientation_unreachable", "no exact solution reproduces the requested orientation")
        sols = []
        limited: list[str] = []
        for q, br in distinct:
            eq = self._equivalents(q)
            if eq:
                sols.append(IKSolution(eq[0], br, tuple(eq)))
            else:
                limited.append(_limit_text(q, self.lower, self.upper))
        if not sols:
            return IKResult((), "joint_limits", f"{len(distinct)} exact solution(s) exist but all violate joint limits: " + "; ".join(limited[:4]))
        return IKResult(tuple(sols))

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

    # -- nearest to seed ---------------------------------------------------------------------------
    def solve_nearest(self, T_flange: np.ndarray, seed) -> np.ndarray | None:
        """The solution closest to ``seed`` (max-norm over joints, using the best turn per wide joint).

        Fast path: Newton on f from the seed's own theta6 on the seed's branch; accepted when it lands
        within 0.5 rad of the seed on every joint. Otherwise all solutions are enumerated.
        """
        T = np.asarray(T_flange, dtype=float)
        seed = np.asarray(seed, dtype=float)
        br = self._branch_of(seed)
        b = np.array([br[0] * 2 + (0 if br[1] > 0 else 1)])
        roots, rb = self._newton(T, np.array([seed[5]]), b, iters=6)
        if roots.size:
            q = self._complete(T, roots, np.where(rb >= 2, 1, 0), np.where(rb % 2 == 0, 1.0, -1.0))[0]
            q = self._nearest_turns(q, seed)
            if q is not None and np.max(np.abs(q - seed)) < 0.5:
                dp, dr = pose_error(self.kin.link_frames(q)[5], T)
                if dp < POSITION_TOL_M and dr < ROTATION_TOL_RAD:
                    return q
        res = self.solve_all(T)
        best, best_d = None, math.inf
        for s in res.solutions:
            q = self._nearest_turns(s.q, seed)
            if q is None:
                continue
            d = float(np.max(np.abs(q - seed)))
            if d < best_d:
                best, best_d = q, d
        return best

    def _nearest_turns(self, q: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        q = q.copy()
        for j in range(6):
            q[j] = seed[j] + (math.remainder(q[j] - seed[j], _TWO_PI))
            if q[j] > self.upper[j]:
                q[j] -= _TWO_PI
            if q[j] < self.lower[j]:
                q[j] += _TWO_PI
            if not (self.lower[j] - 1e-9 <= q[j] <= self.upper[j] + 1e-9):
                return None
        return q

    def _branch_of(self, q: np.ndarray) -> tuple[int, int]:
        """(shoulder, elbow) of a configuration: which of the four closed-form branches produced it."""
        W = self.kin.link_frames(q)[3, :3, 3]
        th1_direct = math.atan2(W[1], W[0])
        shoulder = 0 if abs(math.remainder(q[0] - th1_direct, _TWO_PI)) < math.pi / 2 else 1
        gamma = math.remainder(q[2] + THETA3_OFFSET + _BETA, _TWO_PI)
        return shoulder, (1 if gamma >= 0 else -1)

    def require(self, T_flange: np.ndarray) -> IKResult:
        """solve_all, raising Infeasible with the reason when there is no solution."""
        res = self.solve_all(T_flange)
        if not res.ok:
            raise Infeasible(res.detail, code=res.reason)
        return res


_ROTX_M90 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
_ROTX_P90 = _ROTX_M90.T


def _angdist(a: np.ndarray, b: np.ndarray) -> float:
    d = np.mod(a - b + math.pi, _TWO_PI) - math.pi
    return float(np.max(np.abs(d)))


def _limit_text(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> str:
    bad = [f"J{j + 1}={math.degrees(q[j]):.1f} deg outside [{math.degrees(lo[j]):.0f}, {math.degrees(hi[j]):.0f}]"
           for j in range(6) if not (lo[j] - 1e-9 <= q[j] <= hi[j] + 1e-9)]
    return ", ".join(bad)
