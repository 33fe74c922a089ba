"""State and motion validity against the collision world; clearances and per-region distances.

One ``CollisionChecker`` per worker (it owns the FCL objects it moves). The hot path is batched:
one vectorized FK for all states of a call, then three stages per (state, body pair):

1. bounding spheres in numpy (every pair the allowed-collision matrix leaves);
2. exact numpy segment distances for capsule/sphere pairs, and for pairs with a box a lower bound
   (separating-axis gaps on the box's axes) and an upper bound (point-to-box distances);
   cylinders are bounded by their enclosing capsules;
3. python-fcl decides every pair the numpy bounds leave within ``FCL_BAND_M`` of its margin.

So python-fcl is the authority for every close call: a pair is declared free without it only when
a conservative bound already clears its margin by more than the band, and declared in collision
without it only when an upper bound is already inside the margin.

"Collision" means margin violation: a state collides when some pair is closer than its margin
(the sum of both bodies' ``margin_m``; arm self pairs use ``SELF_MARGIN_M``). Clearance is signed:
distance minus margin, negative when the margin is penetrated.

Motion checks (docs/SCENE.md gives the derivation): a joint step dq moves no point of body k by
more than ``sum_j rho[k, j] |dq_j|`` (rho = bound on the distance of the body from joint j's axis).
Coarse samples whose clearance lower bounds cover the step (c_i + c_{i+1} >= bound) prove the
interval free; intervals they do not cover are checked at ``max_step_m`` of Cartesian motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import fcl
import numpy as np

from collision_models.geometry import fcl_geometry, fcl_transform
from collision_models.loader import objects_table
from collision_models.spec import rotation_z_to

from .errors import InvalidInput
from .kinematics import Kinematics
from .poses import Pose
from .robot_model import RobotModel
from .scene import Scene

FCL_BAND_M = 1e-3
SELF_MARGIN_M = 0.005
MAX_STEP_M = 0.008  # Cartesian resolution of the fallback discrete motion check
COARSE_STEP_M = 0.05  # spacing of the first, coverage-proving samples of an edge
_FRAME_INDEX = {"link_base": 0, **{f"link{i}": i for i in range(1, 7)}, "tcp": 7}
_DREQ = fcl.DistanceRequest(enable_signed_distance=True)


@dataclass(frozen=True)
class AttachedObject:
    """An object carried by the gripper; ``pose`` = object centre in the TCP frame (shape axis = local z)."""

    name: str
    shape: str
    size: tuple[float, ...]
    pose: Pose = field(default_factory=lambda: Pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
    margin_m: float = 0.01

    @staticmethod
    def named(name: str) -> "AttachedObject":
        objs = objects_table()
        if name not in objs:
            raise InvalidInput(f"unknown object {name!r}; use one of {sorted(objs)} (collision_models/bodies/objects.yaml)",
                               field="object")
        o = objs[name]
        return AttachedObject(name, o["shape"], tuple(float(v) for v in o["size"]), Pose.from_dict(o["pose"]), float(o.get("margin_m", 0.01)))


@dataclass(frozen=True)
class ContactReport:
    """One state's verdict. ``min_clearance_m`` is signed (negative = inside a margin)."""

    collision: bool
    min_clearance_m: float
    closest: tuple[str, str]
    distance_m: float  # the closest pair's signed distance, before its margin

    def to_dict(self) -> dict:
        return {"ok": True, "collision": self.collision, "min_clearance_m": float(self.min_clearance_m),
                "closest": list(self.closest)}


@dataclass(frozen=True)
class _Moving:
    name: str  # body name for the ACM and reports (arm link, gripper, or the attached object's name)
    frame: int  # 0 base, 1..6 link1..6, 7 tcp
    a: np.ndarray  # bounding segment in the frame
    b: np.ndarray
    radius: float
    exact: bool  # the segment + radius is the shape itself (capsule/sphere)
    local: np.ndarray  # 4x4 pose of the FCL geometry in the frame
    geometry: object
    margin: float
    attached: bool


class CollisionChecker:
    """Validity and clearance of joint states in one scene, for one worker."""

    def __init__(self, scene: Scene | str | None = None, robot: RobotModel | None = None, *,
                 attached: tuple[AttachedObject, ...] = (), allow: tuple[tuple[str, str], ...] = (),
                 max_step_m: float = MAX_STEP_M):
        self.scene = Scene.load(scene) if not isinstance(scene, Scene) else scene
        self.robot = robot or RobotModel.default()
        self.kin = Kinematics(self.robot)
        self.max_step_m = float(max_step_m)
        self.allow = tuple(allow)
        self._allow = frozenset(frozenset(p) for p in allow)
        self.attached: tuple[AttachedObject, ...] = tuple(attached)
        self._build()

    # -- attached objects ----------------------------------------------------------------------
    def with_attached(self, obj: AttachedObject | str) -> "CollisionChecker":
        """A new checker carrying ``obj`` too (this one is unchanged)."""
        obj = AttachedObject.named(obj) if isinstance(obj, str) else obj
        return CollisionChecker(self.scene, self.robot, attached=self.attached + (obj,), allow=self.allow, max_step_m=self.max_step_m)

    def attach(self, obj: AttachedObject | str) -> None:
        obj = AttachedObject.named(obj) if isinstance(obj, str) else obj
        self.attached = tuple(a for a in self.attached if a.name != obj.name) + (obj,)
        self._build()

    def detach(self, name: str | None = None) -> None:
        self.attached = () if name is None else tuple(a for a in self.attached if a.name != name)
        self._build()

    # -- construction ----------------------------------------------------------------------------
    def _allowed(self, a: _Moving, other: str) -> bool:
        if frozenset((a.name, other)) in self._allow:
            return True
        return self.scene.allowed(a.name, other, attached=a.attached)

    def _build(self) -> None:
        sc = self.scene
        mov: list[_Moving] = []
        for s in sc.arm_shapes:
            a, b = np.asarray(s.a, float), np.asarray(s.b, float)
            local = np.eye(4)
            ax = b - a
            L = float(np.linalg.norm(ax))
            local[:3, :3] = rotation_z_to(ax if L > 1e-12 else np.array([0.0, 0.0, 1.0]))
            local[:3, 3] = (a + b) / 2
            geom = fcl.Capsule(s.radius, L) if L > 1e-12 else fcl.Sphere(s.radius)
            mov.append(_Moving(s.link, _FRAME_INDEX[s.parent], a, b, s.radius, True, local, geom, 0.0, False))
        for o in self.attached:
            T = o.pose.matrix()
            a, b, r, exact = _bounding_segment(o.shape, o.size, T)
            mov.append(_Moving(o.name, 7, a, b, r, exact, T, fcl_geometry(o.shape, o.size), o.margin_m, True))
        self._mov = mov
        self._fcl_mov = [fcl.CollisionObject(m.geometry, fcl.Transform()) for m in mov]
        K = len(mov)
        self._mf = np.array([m.frame for m in mov])
        self._ma = np.stack([m.a for m in mov])
        self._mb = np.stack([m.b for m in mov])
        self._mr = np.array([m.radius for m in mov])
        # a body is static when it rides on the base, or on link1 with its segment on the joint-1 axis
        static = np.array([m.frame == 0 or (m.frame == 1 and np.allclose(m.a[:2], 0) and np.allclose(m.b[:2], 0)) for m in mov])
        self._static = static

        # world bodies: 'cap' (segment + radius; exact for sphere/capsule) or 'box'
        W = len(sc.bodies)
        wp0 = np.zeros((W, 3)); wp1 = np.zeros((W, 3)); wr = np.zeros(W); wexact = np.zeros(W, bool)
        wbox = np.zeros(W, bool); wc = np.zeros((W, 3)); wR = np.tile(np.eye(3), (W, 1, 1)); wh = np.zeros((W, 3))
        wrad = np.zeros(W); wmargin = np.zeros(W)
        for i, bd in enumerate(sc.bodies):
            wmargin[i] = bd.margin_m
            wc[i] = bd.T[:3, 3]
            if bd.shape == "box":
                wbox[i] = True
                wR[i] = bd.T[:3, :3]
                wh[i] = np.asarray(bd.size) / 2
                wrad[i] = float(np.linalg.norm(wh[i]))
            else:
                a, b, r, exact = _bounding_segment(bd.shape, bd.size, bd.T)
                wp0[i], wp1[i], wr[i], wexact[i] = a, b, r, exact
                wrad[i] = float(np.linalg.norm(b - a)) / 2 + r
        self._w = dict(p0=wp0, p1=wp1, r=wr, exact=wexact, box=wbox, c=wc, R=wR, h=wh, rad=wrad, margin=wmargin)

        # displacement bounds rho[k, j] (m per rad) and static reach of each moving body
        self._rho = self._rho_bounds()
        reach_c, reach_r = self._reach()
        # env pairs: moving (non-static) x world, not allowed, and within reach
        ek, em = [], []
        static_pairs = []
        for k, m in enumerate(mov):
            for i, bd in enumerate(sc.bodies):
                if self._allowed(m, bd.name):
                    continue
                if static[k]:
                    static_pairs.append((k, i))
                    continue
                if np.linalg.norm(wc[i] - reach_c[k]) - wrad[i] > reach_r[k] + wmargin[i] + m.margin + 0.05:
                    continue
                ek.append(k); em.append(i)
        self._ek = np.array(ek, int); self._em = np.array(em, int)
        self._emargin = wmargin[self._em] + np.array([mov[k].margin for k in ek], float).reshape(-1)
        self._ebox = wbox[self._em]
        # bounding-sphere radius of each moving body (rigid: constant) and the stage-1 sum per pair
        self._mhalf = np.linalg.norm(self._mb - self._ma, axis=1) / 2 + self._mr
        self._e_sum = self._mhalf[self._ek] + wrad[self._em] + self._emargin
        self._e_thr2 = (self._e_sum + FCL_BAND_M) ** 2
        self._wc_e = wc[self._em]
        self._eexact = ~self._ebox & wexact[self._em] & np.array([mov[k].exact for k in ek], bool)
        # moving body is its bounding capsule: only then is a capsule-to-box distance an upper bound
        self._emov_exact = np.array([mov[k].exact for k in ek], bool)
        # self pairs: moving x moving, not allowed, not both static, not on the same link
        sa, sb = [], []
        for i in range(K):
            for j in range(i + 1, K):
                if mov[i].name == mov[j].name or (static[i] and static[j]):
                    continue
                if frozenset((mov[i].name, mov[j].name)) in self._allow:
                    continue
                ai = mov[i].attached and self.scene.allowed(mov[i].name, mov[j].name, attached=True)
                aj = mov[j].attached and self.scene.allowed(mov[j].name, mov[i].name, attached=True)
                if ai or aj or self.scene.allowed(mov[i].name, mov[j].name):
                    continue
                sa.append(i); sb.append(j)
        self._sa = np.array(sa, int); self._sb = np.array(sb, int)
        self._smargin = np.array([SELF_MARGIN_M + mov[i].margin + mov[j].margin for i, j in zip(sa, sb)])
        self._sexact = np.array([mov[i].exact and mov[j].exact for i, j in zip(sa, sb)], bool)
        self._s_sum = self._mhalf[self._sa] + self._mhalf[self._sb] + self._smargin
        self._s_thr2 = (self._s_sum + FCL_BAND_M) ** 2
        # static arm bodies vs the world: constant; checked once (a bad mount is a scene error)
        self._static_clear, self._static_pair, self._static_dist = math.inf, ("", ""), math.inf
        I = np.eye(4)[None].repeat(8, axis=0)
        for k, i in static_pairs:
            d = self._fcl_pair_distance(k, i, I)
            c = d - (wmargin[i] + mov[k].margin)
            if c < self._static_clear:
                self._static_clear, self._static_pair, self._static_dist = c, (mov[k].name, sc.bodies[i].name), d
        if self._static_clear < 0:
            from .errors import SceneError

            raise SceneError(
                f"scene {sc.name!r}: the arm's {self._static_pair[0]} is within the margin of {self._static_pair[1]!r} "
                f"(clearance {self._static_clear * 1000:.0f} mm) whatever the joints; move the mount or that body",
                field="mount")
        # region bookkeeping: moving bodies near the tool (gripper, attached) vs each user region
        self._tool_k = np.array([k for k, m in enumerate(mov) if m.name == "gripper" or m.attached], int)
        self._region_bodies = {r: np.array([sc.index[n] for n in names], int) for r, names in sc.regions.items()}

    def _rho_bounds(self) -> np.ndarray:
        """rho[k, j]: an upper bound on the distance of any point of moving body k from joint j's axis."""
        dh = self.robot.dh
        hop = [math.hypot(r.a, r.d) for r in dh]  # |origin of frame i in frame i-1|, i = 1..6
        tcp = float(np.linalg.norm(self.robot.tcp_offset[:3, 3]))
        rho = np.zeros((len(self._mov), 6))
        for k, m in enumerate(self._mov):
            ext = max(np.linalg.norm(m.a), np.linalg.norm(m.b)) + m.radius
            last = 6 if m.frame == 7 else m.frame  # joints 1..last move this body
            for j in range(1, last + 1):
                # from joint j's frame origin to body k's frame origin: the hops j+1..frame
                chain = sum(hop[i] for i in range(j, min(m.frame, 6)))
                if m.frame == 7:
                    chain += tcp
                rho[k, j - 1] = chain + ext
        return rho

    def _reach(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, radius) of a sphere holding each moving body in every configuration (pair pruning).

        Bodies beyond link 1 hang from the shoulder (frame-2 origin, on the joint-1 axis, fixed in the base)."""
        dh = self.robot.dh
        hop = [math.hypot(r.a, r.d) for r in dh]
        tcp = float(np.linalg.norm(self.robot.tcp_offset[:3, 3]))
        shoulder = np.array([0.0, 0.0, dh[0].d + dh[1].d])
        centres, radii = [], []
        for m in self._mov:
            ext = max(np.linalg.norm(m.a), np.linalg.norm(m.b)) + m.radius
            if m.frame >= 2:
                centres.append(shoulder)
                radii.append(sum(hop[2: min(m.frame, 6)]) + (tcp if m.frame == 7 else 0.0) + ext)
            else:
                centres.append(np.zeros(3))
                radii.append(sum(hop[: m.frame]) + ext)
        return np.array(centres), np.array(radii)

    # -- frames ------------------------------------------------------------------------------------
    def _frames(self, Q: np.ndarray) -> np.ndarray:
        """(N, 8, 4, 4): base (identity), link1..link6, tcp."""
        F = self.kin.link_frames_batch(Q)
        out = np.empty((F.shape[0], 8, 4, 4))
        out[:, 0] = np.eye(4)
        out[:, 1:] = F
        return out

    def _segments(self, F: np.ndarray, ks: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(N, K, 3) ends of the bounding segments of every moving body (or only of bodies ``ks``)."""
        mf, ma, mb = (self._mf, self._ma, self._mb) if ks is None else (self._mf[ks], self._ma[ks], self._mb[ks])
        Fk = F[:, mf]  # (N, K, 4, 4)
        R, t = Fk[..., :3, :3], Fk[..., :3, 3]
        A = np.einsum("nkij,kj->nki", R, ma) + t
        B = np.einsum("nkij,kj->nki", R, mb) + t
        return A, B

    def _fcl_pair_distance(self, k: int, i: int | None, Fn: np.ndarray, k2: int | None = None) -> float:
        """python-fcl signed distance of moving body k (at frames Fn) to world body i, or to moving body k2."""
        m = self._mov[k]
        o = self._fcl_mov[k]
        o.setTransform(fcl_transform(Fn[m.frame] @ m.local))
        if k2 is None:
            other = self.scene.fcl_objects[i]
        else:
            m2 = self._mov[k2]
            other = self._fcl_mov[k2]
            other.setTransform(fcl_transform(Fn[m2.frame] @ m2.local))
        return float(fcl.distance(o, other, _DREQ, fcl.DistanceResult()))

    # -- the three stages ------------------------------------------------------------------------
    def _pair_bounds(self, A, B, full: bool, values: bool = True):
        """Lower/upper bounds of clearance (distance - margin) for env pairs (N, Pe) and self pairs (N, Ps).

        With ``full`` every pair gets stage-2 bounds. Otherwise pairs whose bounding spheres clear the
        band keep the sphere bound (``values``) or +inf (only the verdict is wanted); their ub is +inf.
        """
        w = self._w
        N = A.shape[0]
        ek, em = self._ek, self._em
        C = (A + B) * 0.5
        Pe = ek.size
        lb_e = np.full((N, Pe), np.inf); ub_e = np.full((N, Pe), np.inf)
        if Pe:
            n_i, p_i = _sphere_stage(C[:, ek] - self._wc_e, self._e_sum, self._e_thr2, full, values, lb_e)
            if n_i.size:
                k = ek[p_i]; m = em[p_i]
                a, b, r = A[n_i, k], B[n_i, k], self._mr[k]
                isbox = self._ebox[p_i]
                lb = np.empty(n_i.size); ub = np.empty(n_i.size)
                cap = ~isbox
                if cap.any():
                    sd = _segseg(a[cap], b[cap], w["p0"][m[cap]], w["p1"][m[cap]])
                    dd = sd - r[cap] - w["r"][m[cap]]
                    # crossing axes: the penetration depth is unknown, so no finite lower bound
                    lb[cap] = np.where(sd > 1e-9, dd, -np.inf)
                    ub[cap] = np.where(self._eexact[p_i[cap]], dd, np.inf)
                if isbox.any():
                    lo, hi = _seg_box_bounds(a[isbox], b[isbox], w["c"][m[isbox]], w["R"][m[isbox]], w["h"][m[isbox]])
                    lb[isbox] = lo - r[isbox]
                    # an attached box is only enclosed by its capsule: the capsule's distance is a
                    # lower bound of its own, never an upper one
                    ub[isbox] = np.where(self._emov_exact[p_i[isbox]], hi - r[isbox], np.inf)
                mg = self._emargin[p_i]
                lb_e[n_i, p_i] = lb - mg
                ub_e[n_i, p_i] = ub - mg
        Ps = self._sa.size
        lb_s = np.full((N, Ps), np.inf); ub_s = np.full((N, Ps), np.inf)
        if Ps:
            sa, sb = self._sa, self._sb
            n_i, p_i = _sphere_stage(C[:, sa] - C[:, sb], self._s_sum, self._s_thr2, full, values, lb_s)
            if n_i.size:
                ia, ib = sa[p_i], sb[p_i]
                sd = _segseg(A[n_i, ia], B[n_i, ia], A[n_i, ib], B[n_i, ib])
                dd = sd - self._mr[ia] - self._mr[ib] - self._smargin[p_i]
                lb_s[n_i, p_i] = np.where(sd > 1e-9, dd, -np.inf)
                ub_s[n_i, p_i] = np.where(self._sexact[p_i], dd, np.inf)
        return lb_e, ub_e, lb_s, ub_s

    def _resolve(self, F, lb_e, ub_e, lb_s, ub_s):
        """Stage 3: collision flag per state; python-fcl for pairs the bounds leave undecided.

        Updates the bound arrays in place with the FCL values it computed (both bounds = exact).
        """
        N = lb_e.shape[0]
        hit = np.zeros(N, bool)
        if lb_e.size:
            hit |= (ub_e < -FCL_BAND_M).any(axis=1)
        if lb_s.size:
            hit |= (ub_s < -FCL_BAND_M).any(axis=1)
        amb_e = (lb_e <= FCL_BAND_M) & (ub_e >= -FCL_BAND_M) & ~hit[:, None]
        amb_s = (lb_s <= FCL_BAND_M) & (ub_s >= -FCL_BAND_M) & ~hit[:, None]
        for n, p in zip(*np.nonzero(amb_e)):
            if hit[n]:
                continue
            v = min(self._fcl_pair_distance(self._ek[p], self._em[p], F[n]) - self._emargin[p], ub_e[n, p])
            lb_e[n, p] = ub_e[n, p] = v
            if v < 0:
                hit[n] = True
        for n, p in zip(*np.nonzero(amb_s)):
            if hit[n]:
                continue
            v = min(self._fcl_pair_distance(self._sa[p], None, F[n], k2=self._sb[p]) - self._smargin[p], ub_s[n, p])
            lb_s[n, p] = ub_s[n, p] = v
            if v < 0:
                hit[n] = True
        return hit

    def _evaluate(self, Q: np.ndarray) -> np.ndarray:
        """(N,) bool: True where some pair is inside its margin (verdict only, no clearance values)."""
        F = self._frames(Q)
        A, B = self._segments(F)
        lb_e, ub_e, lb_s, ub_s = self._pair_bounds(A, B, full=False, values=False)
        return self._resolve(F, lb_e, ub_e, lb_s, ub_s)

    # -- public API ------------------------------------------------------------------------------
    def states_valid(self, Q) -> np.ndarray:
        """(N,) bool: True where the state keeps every margin (self + world)."""
        Q = _states(Q)
        return ~self._evaluate(Q)

    def is_valid(self, q) -> bool:
        return bool(self.states_valid(np.asarray(q, float)[None])[0])

    def clearances(self, Q) -> np.ndarray:
        """(N,) exact signed min clearance (distance - margin) over every checked pair."""
        return np.array([r[0] for r in self._clearances(_states(Q))])

    def check(self, q) -> ContactReport:
        rep, = self.check_many(np.asarray(q, float)[None])
        return rep

    def check_many(self, Q) -> list[ContactReport]:
        """``check`` of every state of Q (N, 6), with one batched FK and bounds pass."""
        return [ContactReport(bool(c < 0), float(c), pair, float(dist)) for c, pair, dist in self._clearances(_states(Q))]

    def _clearances(self, Q: np.ndarray):
        F = self._frames(Q)
        A, B = self._segments(F)
        lb_e, ub_e, lb_s, ub_s = self._pair_bounds(A, B, full=True)
        n_e = lb_e.shape[1]
        lb = np.concatenate([lb_e, lb_s], axis=1)
        ub = np.concatenate([ub_e, ub_s], axis=1)
        return [self._state_clearance(n, lb, ub, F, n_e) for n in range(Q.shape[0])]

    def _state_clearance(self, n: int, lb, ub, F, n_e: int, best: float | None = None):
        """Branch and bound over the pairs of state n: exact values (python-fcl) only while a lower
        bound can still beat ``best``. Returns (clearance, pair names, distance)."""
        order = np.argsort(lb[n])
        start = self._static_clear if best is None else min(best, self._static_clear)
        best_v, best_p, best_d = start, -1, self._static_dist
        for p in order:
            if lb[n, p] >= best_v:
                break
            v, d = self._exact_pair(int(p), n_e, F[n], ub[n, p])
            if v < best_v:
                best_v, best_p, best_d = v, int(p), d
        if best_p < 0:
            return best_v, self._static_pair, best_d
        return best_v, self._pair_names(best_p, n_e), best_d

    def min_clearance(self, Q) -> tuple[float, int, tuple[str, str]]:
        """Exact minimum clearance over all states of Q, (value, state index, pair), for the price of
        the few states whose lower bounds could hold it: states are visited in order of their best
        lower bound and the search stops when no remaining state can go below the minimum found."""
        Q = _states(Q)
        F = self._frames(Q)
        A, B = self._segments(F)
        lb_e, ub_e, lb_s, ub_s = self._pair_bounds(A, B, full=False)  # sphere bounds suffice far away
        n_e = lb_e.shape[1]
        lb = np.concatenate([lb_e, lb_s], axis=1)
        ub = np.concatenate([ub_e, ub_s], axis=1)
        state_lb = lb.min(axis=1) if lb.shape[1] else np.full(len(Q), np.inf)
        best, best_n, best_pair = self._static_clear, 0, self._static_pair
        for n in np.argsort(state_lb):
            if state_lb[n] >= best:
                break
            v, pair, _ = self._state_clearance(int(n), lb, ub, F, n_e, best)
            if v < best:
                best, best_n, best_pair = v, int(n), pair
        return float(best), best_n, best_pair

    def _exact_pair(self, p: int, n_e: int, Fn: np.ndarray, ub: float = math.inf) -> tuple[float, float]:
        """(clearance, distance) of pair p: python-fcl's value, capped by a numpy upper bound.

        The cap matters: python-fcl's GJK overestimates capsule distances by up to ~1.5e-3 relative
        (0.26 mm at 0.17 m, against an exact segment distance and brute-force surface sampling),
        so a free verdict needs python-fcl *and* the upper bound to clear the margin."""
        if p < n_e:
            mg = self._emargin[p]
            d = self._fcl_pair_distance(self._ek[p], self._em[p], Fn)
        else:
            mg = self._smargin[p - n_e]
            d = self._fcl_pair_distance(self._sa[p - n_e], None, Fn, k2=self._sb[p - n_e])
        d = min(d, ub + mg)
        return d - mg, d

    def _pair_names(self, p: int, n_e: int) -> tuple[str, str]:
        if p < n_e:
            return self._mov[self._ek[p]].name, self.scene.bodies[self._em[p]].name
        q = p - n_e
        return self._mov[self._sa[q]].name, self._mov[self._sb[q]].name

    def displacement_bound(self, q0, q1) -> float:
        """Upper bound (m) on how far any point of any moving body travels on the straight joint path q0 -> q1."""
        dq = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
        return float(np.max(self._rho @ dq))

    def motion_valid(self, q0, q1) -> bool:
        """True when the straight joint-space segment q0 -> q1 keeps every margin (docs/SCENE.md)."""
        q0 = np.asarray(q0, float); q1 = np.asarray(q1, float)
        Dk = self._rho @ np.abs(q1 - q0)  # per moving body: how far any of its points can travel
        Dk[self._static] = 0.0
        D = float(Dk.max())
        m = max(1, math.ceil(D / COARSE_STEP_M))
        t = np.linspace(0.0, 1.0, m + 1)
        Q = q0 + t[:, None] * (q1 - q0)
        F = self._frames(Q)
        A, B = self._segments(F)
        lb_e, ub_e, lb_s, ub_s = self._pair_bounds(A, B, full=False)
        if self._resolve(F, lb_e, ub_e, lb_s, ub_s).any():
            return False
        # coverage per pair: the two ends' clearances must exceed what the pair can close in between
        need_e = Dk[self._ek] / m
        need_s = (Dk[self._sa] + Dk[self._sb]) / m
        bad = ((lb_e[:-1] + lb_e[1:]) < need_e).any(axis=1) | ((lb_s[:-1] + lb_s[1:]) < need_s).any(axis=1)
        bad = np.nonzero(bad)[0]
        if bad.size == 0:
            return True
        sub = max(2, math.ceil((D / m) / self.max_step_m))
        s = np.arange(1, sub) / sub
        Qf = (Q[bad][:, None, :] + s[None, :, None] * (Q[bad + 1] - Q[bad])[:, None, :]).reshape(-1, 6)
        return bool(not self._evaluate(Qf).any())

    def region_distances(self, Q) -> dict[str, np.ndarray]:
        """Per user region, a lower bound (exact for capsule/sphere bodies) on the signed distance
        from the gripper and any attached object to that region's bodies, (N,) each, metres."""
        Q = _states(Q)
        F = self._frames(Q)
        tk = self._tool_k
        A, B = self._segments(F, tk)  # (N, len(tk), 3): only the tool bodies are read
        w = self._w
        out = {}
        for region, idx in self._region_bodies.items():
            best = np.full(Q.shape[0], np.inf)
            for t, k in enumerate(tk):
                a, b, r = A[:, t], B[:, t], self._mr[k]
                for i in idx:
                    if w["box"][i]:
                        n = a.shape[0]
                        lo, _ = _seg_box_bounds(a, b, np.broadcast_to(w["c"][i], (n, 3)), np.broadcast_to(w["R"][i], (n, 3, 3)),
                                                np.broadcast_to(w["h"][i], (n, 3)))
                        d = lo - r
                    else:
                        d = _segseg(a, b, np.broadcast_to(w["p0"][i], a.shape), np.broadcast_to(w["p1"][i], a.shape)) - r - w["r"][i]
                    best = np.minimum(best, d)
            out[region] = best
        return out

    @property
    def pair_counts(self) -> dict[str, int]:
        return {"world": int(self._ek.size), "self": int(self._sa.size)}


def _states(Q) -> np.ndarray:
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    if Q.shape[-1] != 6:
        raise InvalidInput(f"joint states need 6 values each, got shape {Q.shape}", field="joints")
    return Q


def _sphere_stage(diff, radii_sum, thr2, full: bool, values: bool, lb) -> tuple[np.ndarray, np.ndarray]:
    """Stage 1 for env or self pairs: bounding-sphere lower bounds into ``lb`` (when ``values``) and
    the (state, pair) indices that need stage 2 (all of them with ``full``)."""
    d2 = np.einsum("npi,npi->np", diff, diff)
    if values:
        lb[:] = np.sqrt(d2) - radii_sum
    return np.nonzero(np.ones(d2.shape, bool) if full else d2 < thr2)


def _bounding_segment(shape: str, size, T: np.ndarray):
    """(a, b, radius, exact) of a capsule enclosing the shape, in the frame T is given in."""
    s = [float(v) for v in size]
    R, t = T[:3, :3], T[:3, 3]
    if shape == "sphere":
        return t.copy(), t.copy(), s[0], True
    if shape in ("capsule", "cylinder"):
        h = s[1] / 2
        return t - R[:, 2] * h, t + R[:, 2] * h, s[0], shape == "capsule"
    # box: segment along the longest axis, radius = the half-diagonal of the other two
    h = np.asarray(s) / 2
    ax = int(np.argmax(h))
    others = [i for i in range(3) if i != ax]
    r = float(math.hypot(h[others[0]], h[others[1]]))
    return t - R[:, ax] * h[ax], t + R[:, ax] * h[ax], r, False


def _segseg(P1, Q1, P2, Q2) -> np.ndarray:
    """Distance between segments P1Q1 and P2Q2 (arrays (M, 3)); exact, handles degenerate segments."""
    d1 = Q1 - P1
    d2 = Q2 - P2
    r = P1 - P2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    eps = 1e-14
    a_ok = a > eps
    e_ok = e > eps
    denom = a * e - b * b
    safe_a = np.where(a_ok, a, 1.0)
    safe_e = np.where(e_ok, e, 1.0)
    s = np.where(denom > eps * np.maximum(a * e, eps), np.clip((b * f - c * e) / np.where(denom > 0, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    lo = t < 0.0
    hi = t > 1.0
    s = np.where(lo, np.clip(-c / safe_a, 0.0, 1.0), np.where(hi, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # degenerate cases
    s = np.where(a_ok, s, 0.0)
    t = np.where(a_ok, t, np.clip(f / safe_e, 0.0, 1.0))
    t = np.where(e_ok, t, 0.0)
    s = np.where(e_ok | ~a_ok, s, np.clip(-c / safe_a, 0.0, 1.0))
    diff = r + d1 * s[:, None] - d2 * t[:, None]
    return np.sqrt(np.einsum("ij,ij->i", diff, diff))


def _seg_box_bounds(a, b, c, R, h) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) bounds of the signed distance between segments ab and boxes (centre c, axes R, half h).

    Lower: the largest separating gap along the box's three axes (a valid bound for convex sets,
    also when penetrating). Upper: the signed point-to-box distance at both ends and at the segment
    point nearest the box centre.
    """
    la = np.einsum("nji,nj->ni", R, a - c)
    lb = np.einsum("nji,nj->ni", R, b - c)
    lo = np.minimum(la, lb)
    hi = np.maximum(la, lb)
    gap = np.maximum(lo - h, -h - hi).max(axis=1)
    d = lb - la
    dd = np.einsum("ij,ij->i", d, d)
    tm = np.clip(-np.einsum("ij,ij->i", la, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    lm = la + d * tm[:, None]
    ub = np.minimum(np.minimum(_point_box(la, h), _point_box(lb, h)), _point_box(lm, h))
    return gap, ub


def _point_box(p, h) -> np.ndarray:
    q = np.abs(p) - h
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return outside + inside


__all__ = ["CollisionChecker", "ContactReport", "AttachedObject", "MAX_STEP_M", "FCL_BAND_M", "SELF_MARGIN_M"]
