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


from .kernels import ik as kernel
from .kinematics import Kinematics
from .robot_model import L1, L2, L5, L6, RobotModel

_D = kernel.D  # elbow -> wrist distance
_CB, _SB = math.cos(kernel.BETA), math.sin(kernel.BETA)
_TWO_PI = 2.0 * math.pi

POSITION_TOL_M = 1e-5  # 0.01 mm
ROTATION_TOL_RAD = math.radians(0.01)
LOCAL_MAX_JUMP_RAD = 0.5  # solve_local: a joint landing this far from the seed is another solution
NEWTON_ITERS = 12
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
        self._grid = np.linspace(-math.pi, math.pi, samples, endpoint=False)
        self._tcp_inv = np.linalg.inv(self.robot.tcp_offset)

    def tcp_to_flange(self, T_tcp: np.ndarray) -> np.ndarray:
        return T_tcp @ self._tcp_inv

    # -- the scalar equation ------------------------------------------------------------------
    @staticmethod
    def _f(T: np.ndarray, th6: np.ndarray, b: np.ndarray):
        """f and the reach mask only, without trigonometry beyond cos/sin theta6 (the hot loop).

        Uses unit complex numbers for the planar angles: e^{i Phi} = e^{i atan2(py,px)}
        * conj(e^{i atan2(D s_gamma, L2 + D c)}) * e^{i gamma} * e^{-i beta}.
        """
        r = T[:3, :3]
        c6, s6 = np.cos(th6), np.sin(th6)
        wc0, wc1, wc2 = T[0, 3] - L6 * r[0, 2], T[1, 3] - L6 * r[1, 2], T[2, 3] - L6 * r[2, 2]
        W0 = wc0 - L5 * (r[0, 0] * c6 - r[0, 1] * s6)
        W1 = wc1 - L5 * (r[1, 0] * c6 - r[1, 1] * s6)
        W2 = wc2 - L5 * (r[2, 0] * c6 - r[2, 1] * s6)
        rho = np.sqrt(W0 * W0 + W1 * W1)
        sgn = np.where(b >= 2, -1.0, 1.0)  # shoulder flip: theta1 + pi
        el = np.where(b % 2 == 0, 1.0, -1.0)
        px = sgn * rho
        py = L1 - W2
        rr = px * px + py * py
        c = (rr - L2 * L2 - _D * _D) / (2.0 * L2 * _D)
        valid = np.abs(c) <= 1.0
        cc = np.clip(c, -1.0, 1.0)
        sg = el * np.sqrt(1.0 - cc * cc)
        # e^{i a1} with a1 = atan2(py, px); e^{i a2} with a2 = atan2(D sg, L2 + D cc)
        n1 = np.sqrt(rr)
        n1 = np.where(n1 > 0, n1, 1.0)
        a1r, a1i = px / n1, py / n1
        qr, qi = L2 + _D * cc, _D * sg
        n2 = np.sqrt(qr * qr + qi * qi)
        a2r, a2i = qr / n2, qi / n2
        # phi2 = a1 - a2 ; Phi = phi2 + gamma - beta
        pr, pi_ = a1r * a2r + a1i * a2i, a1i * a2r - a1r * a2i
        gr, gi = cc * _CB + sg * _SB, sg * _CB - cc * _SB
        cP, sP = pr * gr - pi_ * gi, pr * gi + pi_ * gr
        # theta1 = atan2(W1, W0) (+pi): cos/sin without trig
        rn = np.where(rho > 0, rho, 1.0)
        ct1, st1 = sgn * W0 / rn, sgn * W1 / rn
        z50 = -s6 * r[0, 0] - c6 * r[0, 1]
        z51 = -s6 * r[1, 0] - c6 * r[1, 1]
        z52 = -s6 * r[2, 0] - c6 * r[2, 1]
        f = -sP * (ct1 * z50 + st1 * z51) - cP * z52
        return f, valid, c

    def _complete(self, T: np.ndarray, th6: np.ndarray, shoulder: np.ndarray, elbow: np.ndarray) -> np.ndarray:
        """Full joint vectors (K, 6) for roots theta6 on the given branches."""
        b = (np.asarray(shoulder, np.int64) * 2 + np.where(np.asarray(elbow) > 0, 0, 1)).astype(np.int64)
        return kernel.complete_many(np.ascontiguousarray(T, dtype=float), np.asarray(th6, dtype=float), b)

    # -- all solutions ---------------------------------------------------------------------------
    def solve_all(self, T_flange: np.ndarray) -> IKResult:
        T = np.asarray(T_flange, dtype=float)
        n = self.samples
        grid = self._grid
        step = _TWO_PI / n
        th = np.tile(grid, 4)
        f, valid, c = self._f(T, th, _B4[n])
        # reachability of the wrist point does not depend on the branch: one mask for all four
        V = valid[:n]
        if not V.any():
            return IKResult((), "unreachable", *self._reach(T))
        F = f.reshape(4, n)
        Vn = np.roll(V, -1)
        Fn = np.roll(F, -1, axis=1)
        lo_b, lo_x, hi_x = [], [], []
        # 1. sign changes between valid neighbours
        b, i = np.nonzero((V & Vn)[None, :] & (np.sign(F) != np.sign(Fn)))
        lo_b.append(b); lo_x.append(grid[i]); hi_x.append(grid[i] + step)
        # 2. near-double roots: a local minimum of |f| close to zero hides two roots in one cell
        A = np.abs(F)
        Vp = np.roll(V, 1)
        mb, mi = np.nonzero((V & Vp & Vn)[None, :] & (A <= np.roll(A, 1, axis=1)) & (A <= np.roll(A, -1, axis=1)) & (A < 0.02))
        if mb.size:
            sb, sa, sz = self._subgrid_brackets(T, mb, grid[mi] - step, grid[mi] + step, 24, quadratic=False)
            lo_b.append(sb); lo_x.append(sa); hi_x.append(sz)
        # 3. reach edges: elbow branches meet where |cos| = 1 and f there varies like a square root,
        #    so sample both sides of each edge (found in closed form) on a grid squeezed towards it
        edges = self._reach_edges(T)
        if edges.size:
            eb = np.repeat(np.arange(4), 2 * edges.size)
            e = np.tile(np.concatenate([edges, edges]), 4)
            far = np.tile(np.concatenate([edges - step, edges + step]), 4)
            sb, sa, sz = self._subgrid_brackets(T, eb, e, far, 16, quadratic=True)
            lo_b.append(sb); lo_x.append(sa); hi_x.append(sz)
        bb = np.concatenate(lo_b)
        if bb.size == 0:
            return IKResult((), "orientation_unreachable", "the wrist point is reachable but no joint-6 angle lets joints 4 and 5 reach the orientation; change the tool orientation")
        roots = self._bracketed_roots(T, bb, np.concatenate(lo_x), np.concatenate(hi_x))
        return self._collect(T, np.mod(roots + math.pi, _TWO_PI) - math.pi, bb)

    @staticmethod
    def _shoulder_distance_range(T) -> tuple[float, float, float, float]:
        """|W - O1|^2 = K + A cos(theta6) + B sin(theta6): (K, A, B, M = hypot(A, B))."""
        R = T[:3, :3]
        a = T[:3, 3] - L6 * R[:, 2] - np.array([0.0, 0.0, L1])
        K = float(a @ a + L5 * L5)
        A, B = -2.0 * L5 * float(a @ R[:, 0]), 2.0 * L5 * float(a @ R[:, 1])
        return K, A, B, math.hypot(A, B)

    def _reach(self, T) -> tuple[str, dict]:
        """(message, facts) of a wrist point out of reach: how far (m) and on which side."""
        K, _, _, M = self._shoulder_distance_range(T)
        near, far = math.sqrt(max(0.0, K - M)), math.sqrt(K + M)
        if near > L2 + _D:
            out = near - L2 - _D
            return (f"out of reach: the wrist point is {out * 1000:.1f} mm beyond the arm's reach "
                    f"({(L2 + _D) * 1000:.0f} mm from the shoulder); move the goal closer",
                    {"out_of_reach_m": round(out, 4), "reach_side": "too far"})
        out = _D - L2 - far
        return (f"out of reach: the wrist point is {out * 1000:.1f} mm too close to the shoulder; "
                "move the goal away from the base", {"out_of_reach_m": round(out, 4), "reach_side": "too close"})

    @classmethod
    def _reach_edges(cls, T) -> np.ndarray:
        """theta6 values where the wrist point crosses the reach boundary |W - O1| = L2 +- D.

        |W - O1|^2 = K + A cos(theta6) + B sin(theta6), so each radius gives at most two edges.
        """
        K, A, B, M = cls._shoulder_distance_range(T)
        if M < 1e-12:
            return np.empty(0)
        phi = math.atan2(B, A)
        out = []
        for r in (L2 + _D, _D - L2):
            x = (r * r - K) / M
            if -1.0 <= x <= 1.0:
                d = math.acos(x)
                out.extend((phi + d, phi - d))
        return np.array(out)

    def _subgrid_brackets(self, T, b, a, z, k: int, quadratic: bool):
        """Sign-change brackets of f on k points between a and z (squared spacing towards a if quadratic)."""
        u = np.linspace(0.0, 1.0, k)
        if quadratic:
            u = u * u
        X = a[:, None] + (z - a)[:, None] * u[None, :]
        B = np.repeat(b, k)
        f, _, c = self._f(T, X.ravel(), B)
        f = f.reshape(X.shape)
        v = (np.abs(c) <= 1.0 + 1e-9).reshape(X.shape)  # the edge point itself counts as reachable
        r, j = np.nonzero(v[:, :-1] & v[:, 1:] & (np.sign(f[:, :-1]) != np.sign(f[:, 1:])))
        exact_r, exact_j = np.nonzero(v & (f == 0.0))
        return (np.concatenate([b[r], b[exact_r]]), np.concatenate([X[r, j], X[exact_r, exact_j]]),
                np.concatenate([X[r, j + 1], X[exact_r, exact_j]]))

    def _bracketed_roots(self, T, b, x0, x1, iters: int = 60):
        """Vectorized Illinois (regula falsi) on sign-change brackets; converges to ~1e-15 rad."""
        f0, *_ = self._f(T, x0, b)
        f1, *_ = self._f(T, x1, b)
        side = np.zeros(b.size)
        for _ in range(iters):
            denom = f1 - f0
            x = np.where(denom != 0, x1 - f1 * (x1 - x0) / np.where(denom == 0, 1.0, denom), 0.5 * (x0 + x1))
            fx, *_ = self._f(T, x, b)
            same = np.sign(fx) == np.sign(f1)
            # replace the endpoint on fx's side; halve the stale one (Illinois) to avoid stalling
            f0 = np.where(same, np.where(side > 0, 0.5 * f0, f0), f1)
            x0 = np.where(same, x0, x1)
            side = np.where(same, 1.0, 0.0)
            x1, f1 = x, fx
            if np.all((np.abs(fx) < 1e-14) | (np.abs(x1 - x0) < 1e-13)):
                break
        return x1

    def _collect(self, T: np.ndarray, th6: np.ndarray, b: np.ndarray) -> IKResult:
        if th6.size == 0:
            return IKResult((), "orientation_unreachable", "no joint-6 angle aligns joints 4 and 5 with the requested orientation")
        shoulder = np.where(b >= 2, 1, 0)
        elbow = np.where(b % 2 == 0, 1.0, -1.0)
        Q = self._complete(T, th6, shoulder, elbow)
        Q = np.mod(Q + math.pi, _TWO_PI) - math.pi
        # exactness check against FK (also drops spurious roots), then dedupe
        frames = self.kin.link_frames_batch(Q)[:, 5]
        dp = np.linalg.norm(frames[:, :3, 3] - T[:3, 3], axis=1)
        cos_r = (np.einsum("kij,ij->k", frames[:, :3, :3], T[:3, :3]) - 1.0) / 2.0
        good = np.nonzero((dp < POSITION_TOL_M) & (cos_r > math.cos(ROTATION_TOL_RAD)))[0]
        # pairwise max-norm angle distances of the exact roots, then keep each that is new
        G = Q[good]
        apart = np.abs(np.mod(G[:, None] - G[None] + math.pi, _TWO_PI) - math.pi).max(axis=2) > 1e-6
        kept: list[int] = []
        for i in range(len(good)):
            if apart[i, kept].all():
                kept.append(i)
        distinct = [(G[i], (int(shoulder[good[i]]), int(elbow[good[i]]))) for i in kept]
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
        return self.nearest_of(self.solve_all(np.asarray(T_flange, dtype=float)).solutions, seed)

    def nearest_of(self, solutions, seed) -> np.ndarray | None:
        """Of already enumerated ``solutions`` (IKSolution), the one ``solve_nearest`` picks for ``seed``."""
        seed = np.asarray(seed, dtype=float)
        best, best_d = None, math.inf
        for s in solutions:
            q = self.nearest_turns(s.q, seed)
            if q is None:
                continue
            d = float(np.max(np.abs(q - seed)))
            if d < best_d:
                best, best_d = q, d
        return best

    def nearest_turns(self, q: np.ndarray, seed: np.ndarray) -> np.ndarray | None:
        """q shifted by 2pi per joint to lie nearest the seed within limits (None if impossible)."""
        q = np.array(q, dtype=float)
        return q if kernel.nearest_turns(q, np.asarray(seed, dtype=float), self.lower, self.upper) else None


_B4 = {n: np.repeat(np.arange(4), n) for n in (90, 180, 360, 720)}


def _limit_text(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> str:
    bad = [f"J{j + 1}={math.degrees(q[j]):.1f} deg outside [{math.degrees(lo[j]):.0f}, {math.degrees(hi[j]):.0f}]"
           for j in range(6) if not (lo[j] - 1e-9 <= q[j] <= hi[j] + 1e-9)]
    return ", ".join(bad)
