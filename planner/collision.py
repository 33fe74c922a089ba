"""State and motion validity against the collision world; clearances and per-region distances.

One ``CollisionChecker`` per worker (it owns the FCL objects it moves, one per moving body, moved
in place). The hot path is batched: one FK for all states of a call, then three stages per
(state, body pair):

1. bounding spheres (every pair the allowed-collision matrix leaves);
2. exact segment distances for capsule/sphere pairs; for pairs with a box the exact segment-box
   distance (compiled path) or the separating-axis lower bound and a point-to-box upper bound
   (reference path); an attached box is exact in the compiled path too (box-box: the 15-axis
   separating test and the edge/vertex distances; box-capsule: the capsule's axis to the box), and
   enclosed by its capsule in the reference; cylinders are bounded by their enclosing capsules;
3. python-fcl decides every pair the bounds leave within ``FCL_BAND_M`` of its margin.

Stages 1-2 and the FK run compiled (``planner.kernels.geometry``, one pass per batch) unless the
checker is built with ``compiled=False``, which selects the numpy reference
(``planner.collision_reference``; tests compare them).

So python-fcl is the authority for every close call: a pair is declared free without it only when
a conservative bound already clears its margin by more than the band, and declared in collision
without it only when an upper bound is already inside the margin. A pair whose value is exact and
outside the band (capsules, spheres; boxes, attached boxes included, when compiled) takes that
value without python-fcl.

Every checker of one scene shares the scene's tables (arm bodies, world bodies, the arm-world ACM,
the static clearance per static pair set; ``planner.collision_bodies``, with the carried objects and
the moving bodies' motion bounds): a variant carrying an object is cheap to build.
The search for a stream's minimum clearance carries each pair's bound from setpoint to setpoint
(less its closing bound, below), and so do the region distances under a near cutoff.

Static arm bodies (the base, and link 1's capsule, which lies on the joint-1 axis and so is the
same solid at every joint-1 angle) are checked against the world once, at their true pose; their
clearance takes part in every state's minimum. A world body inside their margin is a scene error.

"Collision" means margin violation: a state collides when some pair is closer than its margin
(the sum of both bodies' ``margin_m``; arm self pairs use ``SELF_MARGIN_M``). Clearance is signed:
distance minus margin, negative when the margin is penetrated.

Motion checks (docs/SCENE.md gives the derivation): a joint step dq moves no point of body k by
more than ``sum_j rho[k, j] |dq_j|`` (rho = bound on the distance of the body from joint j's axis),
and a self pair closes only through the joints between its two bodies' frames. Coarse samples
whose clearance lower bounds cover the step (c_i + c_{i+1} >= bound) prove the interval free; an
interval they do not cover is halved until covered or at most ``max_step_m`` of Cartesian motion.
The compiled path runs the whole check in one kernel call: a pair whose two end bounds cover the
whole segment is not looked at again, the others take their exact bounds at the samples, and
python-fcl decides the (sample, pair) close calls the kernel records; this module's Python path
(every pair at every sample) is the reference, with the same verdicts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import fcl
import numpy as np

from collision_models.geometry import signed_distance
from core.arrays import kernel_input
from core.errors import InvalidInput, SceneError

from . import collision_reference as reference
# _SHARED and _scene_tables are named here too: tests replace the sharing of scene tables on this module
from .collision_bodies import _SHARED, AttachedObject, _Moving, _scene_tables, _shared, attached_body, closing_bounds, reach, rho_bounds  # noqa: F401
from .kernels import geometry as kernels
from .kernels import motion as motion_kernels
from .kinematics import Kinematics
from .robot_model import RobotModel
from .scene import Scene

FCL_BAND_M = 1e-3
SELF_MARGIN_M = 0.005
MAX_STEP_M = 0.008  # Cartesian resolution of the fallback discrete motion check
COARSE_STEP_M = 0.05  # spacing of the first, coverage-proving samples of an edge
_ON_AXIS_M = 1e-12  # a link-1 segment this close to the joint-1 axis is the same solid at every angle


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


class CollisionChecker:
    """Validity and clearance of joint states in one scene, for one worker."""

    def __init__(self, scene: Scene | str | None = None, robot: RobotModel | None = None, *,
                 attached: tuple[AttachedObject, ...] = (), allow: tuple[tuple[str, str], ...] = (),
                 max_step_m: float = MAX_STEP_M, compiled: bool = True,
                 pair_margins: tuple[tuple[str, str, float], ...] = ()):
        self.compiled = bool(compiled)
        self.scene = Scene.load(scene) if not isinstance(scene, Scene) else scene
        self.robot = robot or RobotModel.default()
        self.kin = Kinematics(self.robot)
        self.max_step_m = float(max_step_m)
        self.allow = tuple(allow)
        self._allow = frozenset(frozenset(p) for p in allow)
        self.attached: tuple[AttachedObject, ...] = tuple(attached)
        # (moving body, world body, margin_m): that pair's margin instead of the sum of both bodies'
        # (a spoon's bowl at its stand-off from the face while a bite is presented; docs/SAFETY.md)
        self.pair_margins = tuple((str(a), str(b), float(m)) for a, b, m in pair_margins)
        self._build()

    # -- attached objects ----------------------------------------------------------------------
    def with_attached(self, obj: AttachedObject | str) -> "CollisionChecker":
        """A new checker carrying ``obj`` too (this one is unchanged)."""
        obj = AttachedObject.named(obj) if isinstance(obj, str) else obj
        return CollisionChecker(self.scene, self.robot, attached=self.attached + (obj,), allow=self.allow,
                                max_step_m=self.max_step_m, compiled=self.compiled, pair_margins=self.pair_margins)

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
        shared = _shared(sc)
        mov: list[_Moving] = list(shared.arm)
        mov += [attached_body(o) for o in self.attached]
        self._mov = mov
        self._fcl_mov = [fcl.CollisionObject(m.geometry, fcl.Transform()) for m in mov]
        K = len(mov)
        self._mf = np.array([m.frame for m in mov], np.int64)
        self._ma = np.stack([m.a for m in mov])
        self._mb = np.stack([m.b for m in mov])
        self._mr = np.array([m.radius for m in mov])
        # attached boxes: the box in its frame (centre, axes, half extents; zero half extents: no box)
        self._mbc = np.stack([m.local[:3, 3] for m in mov])
        self._mbR = np.stack([m.local[:3, :3] for m in mov])
        self._mbh = np.stack([m.box if m.box is not None else np.zeros(3) for m in mov])
        mbox = self._mbh[:, 0] > 0
        # static: rides on the base, or on link1 with its segment on the joint-1 axis (a solid of
        # revolution about the axis joint 1 turns it about, so the same solid at every angle)
        static = np.array([m.frame == 0 or (m.frame == 1 and bool(np.all(np.abs(np.r_[m.a[:2], m.b[:2]]) <= _ON_AXIS_M)))
                           for m in mov])
        self._static = static

        # world bodies: 'cap' (segment + radius; exact for sphere/capsule) or 'box' (shared by every checker of the scene)
        self._w = w = shared.world
        W = len(sc.bodies)
        wp0, wp1, wr, wexact, wbox, wc, wR, wh, wrad, wmargin = (w[n] for n in ("p0", "p1", "r", "exact", "box", "c", "R", "h", "rad", "margin"))

        # displacement bounds rho[k, j] (m per rad) and static reach of each moving body
        self._rho = rho_bounds(self.robot, mov)
        reach_c, reach_r = reach(self.robot, mov)
        # env pairs: moving (non-static) x world, not allowed, and within reach
        allowed = np.array([[self._allowed(m, bd.name) for bd in sc.bodies] if m.attached else shared.allowed[k]
                            for k, m in enumerate(mov)], bool).reshape(K, W)
        for pair in self.allow:  # the checker's own allowed contacts, on the arm rows the scene's ACM filled
            for a, b in (pair, pair[::-1]):
                allowed[np.ix_([m.name == a and not m.attached for m in mov], [bd.name == b for bd in sc.bodies])] = True
        far = (np.linalg.norm(wc[None] - reach_c[:, None], axis=2) - wrad[None]
               > reach_r[:, None] + wmargin[None] + np.array([m.margin for m in mov])[:, None] + 0.05)
        static_pairs = [(int(k), int(i)) for k, i in zip(*np.nonzero(~allowed & static[:, None]))]
        ek, em = (list(map(int, x)) for x in np.nonzero(~allowed & ~static[:, None] & ~far))
        self._ek = np.array(ek, np.int64); self._em = np.array(em, np.int64)
        self._emargin = wmargin[self._em] + np.array([mov[k].margin for k in ek], float).reshape(-1)
        for a, b, m in self.pair_margins:
            self._emargin[(np.array([mov[k].name for k in ek]) == a) & (np.array([sc.bodies[i].name for i in em]) == b)] = m
        self._ebox = wbox[self._em]
        # bounding-sphere radius of each moving body (rigid: constant)
        self._mhalf = np.linalg.norm(self._mb - self._ma, axis=1) / 2 + self._mr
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
                # an attached box goes second (the kernel's self pair kinds read it there)
                sa.append(j if mbox[i] and not mbox[j] else i); sb.append(i if mbox[i] and not mbox[j] else j)
        self._smargin = np.array([SELF_MARGIN_M + mov[i].margin + mov[j].margin for i, j in zip(sa, sb)])
        # self pair kinds (kernels.geometry._self_pair): 0 capsules, 1 enclosed, 2 capsule-box, 3 box-box
        self._sa = np.array(sa, np.int64); self._sb = np.array(sb, np.int64)
        self._skind = np.array([3 if mbox[i] and mbox[j] else 2 if mbox[j] and mov[i].exact else
                                0 if mov[i].exact and mov[j].exact else 1 for i, j in zip(sa, sb)], np.int64)
        # every column of the bound arrays: env pairs, then self pairs
        self._n_e = int(self._ek.size)
        self._margin = np.concatenate([self._emargin, self._smargin])
        self._col_k = np.concatenate([self._ek, self._sa])
        self._col_k2 = np.concatenate([np.full(self._n_e, K, np.int64), self._sb])  # K: no second moving body
        ebox_mov = mbox[self._ek]
        self._ekind = ekind = np.where(self._ebox, np.where(self._emov_exact, 2, np.where(ebox_mov, 4, 3)),
                         np.where(self._eexact, 0, np.where(ebox_mov & wexact[self._em], 5, 1))).astype(np.int64)
        c = np.ascontiguousarray
        self._kargs = tuple(c(x) for x in (
            self._mf, self._ma, self._mb, self._mr, self._mhalf, self._mbc, self._mbR, self._mbh,
            self._ek, self._em, ekind, self._emargin, wp0, wp1, wr, wc, wR, wh, wrad,
            self._sa, self._sb, self._skind, self._smargin))
        self._static_clearance(static_pairs)
        self._pair_rho = closing_bounds(self._rho, self._mf, self._ek, self._sa, self._sb)
        self._motion_kargs = (c(self._rho), c(static), c(self._pair_rho), COARSE_STEP_M, self.max_step_m,
                              self.kin._fixed, self.kin._tcp) + self._kargs + (FCL_BAND_M,)
        # region bookkeeping: moving bodies near the tool (gripper, attached) vs each user region
        self._tool_k = np.array([k for k, m in enumerate(mov) if m.name == "gripper" or m.attached], np.int64)
        self._region_bodies = {r: np.array([sc.index[n] for n in names], int) for r, names in sc.regions.items()}
        self._region_names = tuple(self._region_bodies)
        body_region = np.full(W, -1, np.int64)
        for g, idx in enumerate(self._region_bodies.values()):
            body_region[idx] = g
        self._region_kargs = (self._tool_k, body_region, len(self._region_names), c(wbox), c(wp0), c(wp1), c(wr), c(wc), c(wR), c(wh), c(wrad))

    def _static_clearance(self, static_pairs: list[tuple[int, int]]) -> None:
        """Static arm bodies vs the world, once, at their true pose (the frames of any joint state: they
        do not move). Their clearance enters every state's minimum; a body inside their margin is
        refused (a bad mount or a misplaced body is a scene error, not a planning failure)."""
        sc = self.scene
        memo = _shared(sc).static
        key = (id(self.robot), self.compiled, tuple(static_pairs))
        if key in memo and memo[key][0] is self.robot:
            _, self._static_clear, self._static_pair, self._static_dist = memo[key]
            return
        self._static_clearance_of(static_pairs)
        memo[key] = (self.robot, self._static_clear, self._static_pair, self._static_dist)

    def _static_clearance_of(self, static_pairs: list[tuple[int, int]]) -> None:
        sc = self.scene
        F0 = self._frames(np.zeros((1, 6)))
        A, B = self._segments(F0)
        w = self._w
        self._static_clear, self._static_pair, self._static_dist = math.inf, ("", ""), math.inf
        for k, i in static_pairs:
            m = self._mov[k]
            d = self._fcl_pair_distance(k, i, F0[0])
            if m.exact and (w["box"][i] or w["exact"][i]):  # an exact value caps python-fcl's, as per state
                kind = 2 if w["box"][i] else 0
                _, hi = kernels._env_pair(A, B, 0, k, m.radius, kind, i, w["p0"], w["p1"], w["r"], w["c"], w["R"], w["h"],
                                          np.empty(8), math.inf)
                d = min(d, hi)
            c = d - (w["margin"][i] + m.margin)
            if c < self._static_clear:
                self._static_clear, self._static_pair, self._static_dist = c, (m.name, sc.bodies[i].name), d
        if self._static_clear < 0:
            link, body = self._static_pair
            raise SceneError(
                f"scene {sc.name!r}: the arm's {link} is within the margin of {body!r} (clearance "
                f"{self._static_clear * 1000:.0f} mm) at every joint state; move the mount or that body",
                field="mount", arm_link=link, body=body, clearance_mm=round(self._static_clear * 1000, 1))

    # -- frames ------------------------------------------------------------------------------------
    def frames(self, Q) -> np.ndarray:
        """(N, 8, 4, 4) base-frame frames of N joint states: base (identity), link1..link6, TCP.

        Every query below accepts them as ``frames=`` so that a caller computing several things about
        the same states (verification) runs FK once."""
        return self._frames(_states(Q))

    def _frames(self, Q: np.ndarray) -> np.ndarray:
        if self.compiled:
            return self.kin.frames_batch(Q)
        F = self.kin.link_frames_batch(Q)
        out = np.empty((F.shape[0], 8, 4, 4))
        out[:, 0] = np.eye(4)
        out[:, 1:] = F
        return out

    def _given(self, Q, frames) -> tuple[np.ndarray, np.ndarray]:
        Q = _states(Q)
        if frames is None:
            return Q, self._frames(Q)
        F = np.asarray(frames, dtype=float)
        if F.shape != (Q.shape[0], 8, 4, 4):
            raise InvalidInput(f"frames must have shape ({Q.shape[0]}, 8, 4, 4), one set per state; got {F.shape}",
                               field="frames")
        return Q, F

    def _segments(self, F: np.ndarray, ks: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(N, K, 3) ends of the bounding segments of every moving body (or only of bodies ``ks``)."""
        if ks is None:
            return reference.segments(F, self._mf, self._ma, self._mb)
        return reference.segments(F, self._mf[ks], self._ma[ks], self._mb[ks])

    def _place(self, k: int, Fn: np.ndarray) -> fcl.CollisionObject:
        """Moving body k's FCL object, moved in place to frames Fn (no new fcl.Transform per call)."""
        m = self._mov[k]
        T = Fn[m.frame] @ m.local
        o = self._fcl_mov[k]
        o.setRotation(np.ascontiguousarray(T[:3, :3]))
        o.setTranslation(np.ascontiguousarray(T[:3, 3]))
        return o

    def _fcl_pair_distance(self, k: int, i: int | None, Fn: np.ndarray, k2: int | None = None) -> float:
        """Signed distance of moving body k (at frames Fn) to world body i, or to moving body k2
        (collision_models.geometry.signed_distance: closed form for sphere/capsule pairs, python-fcl
        for the others)."""
        o = self._place(k, Fn)
        if k2 is None:
            w = self._w
            other = self.scene.fcl_objects[i]
            other_axis = (w["p0"][i], w["p1"][i], w["r"][i]) if w["exact"][i] else None
        else:
            other, other_axis = self._place(k2, Fn), self._axis(k2, Fn)
        return signed_distance(o, other, self._axis(k, Fn), other_axis)

    def _axis(self, k: int, Fn: np.ndarray):
        """Moving body k's axis segment and radius at frames Fn, when it is a sphere or capsule."""
        m = self._mov[k]
        if not m.exact:
            return None
        R, t = Fn[m.frame][:3, :3], Fn[m.frame][:3, 3]
        return R @ m.a + t, R @ m.b + t, m.radius

    # -- the three stages ------------------------------------------------------------------------
    def _bounds(self, F: np.ndarray, full: bool, values: bool = True):
        """Stages 1-2 for N states: (lb, ub, status) with (N, P) clearance bounds, env pairs in columns
        ``< self._n_e`` then self pairs, and (N,) status 0 free, 1 collision, 2 python-fcl needed."""
        bounds = kernels.pair_bounds if self.compiled else reference.pair_bounds
        return bounds(F, *self._kargs, full, values, FCL_BAND_M)

    def _resolve(self, F, lb, ub, status) -> np.ndarray:
        """Stage 3: (N,) collision flags; python-fcl for the pairs the bounds leave undecided, in the
        states that need it (status 2). Updates the bound arrays with the values it computed."""
        hit = status == 1
        for n in np.nonzero(status == 2)[0]:
            for p in np.nonzero((lb[n] <= FCL_BAND_M) & (ub[n] >= -FCL_BAND_M))[0]:
                v, _ = self._exact_pair(int(p), F[n], ub[n, p], lb[n, p])
                lb[n, p] = ub[n, p] = v
                if v < 0:
                    hit[n] = True
                    break
        return hit

    def _evaluate(self, Q: np.ndarray, F: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: True where some pair is inside its margin (verdict only, no clearance values)."""
        F = self._frames(Q) if F is None else F
        lb, ub, status = self._bounds(F, full=False, values=False)
        if not status.any():
            return np.zeros(len(Q), bool)
        return self._resolve(F, lb, ub, status)

    # -- public API ------------------------------------------------------------------------------
    def states_valid(self, Q, frames=None) -> np.ndarray:
        """(N,) bool: True where the state keeps every margin (self + world)."""
        Q, F = self._given(Q, frames)
        return ~self._evaluate(Q, F)

    def is_valid(self, q) -> bool:
        return bool(self.states_valid(np.asarray(q, float)[None])[0])

    def clearances(self, Q, frames=None) -> np.ndarray:
        """(N,) exact signed min clearance (distance - margin) over every checked pair."""
        return np.array([r[0] for r in self._clearances(*self._given(Q, frames))])

    def check(self, q) -> ContactReport:
        rep, = self.check_many(np.asarray(q, float)[None])
        return rep

    def check_many(self, Q, frames=None) -> list[ContactReport]:
        """``check`` of every state of Q (N, 6), with one batched FK and bounds pass."""
        return [ContactReport(bool(c < 0), float(c), pair, float(dist)) for c, pair, dist in self._clearances(*self._given(Q, frames))]

    def _clearances(self, Q: np.ndarray, F: np.ndarray):
        """Per state: (clearance, pair names, distance), exact."""
        best, arg, cand = self._search(F, per_state=True)
        cur = np.minimum(best, self._static_clear)
        arg = np.where(best < self._static_clear, arg, -1)
        dist = np.where(arg >= 0, best + np.append(self._margin, 0.0)[arg], self._static_dist)
        cs, cp, clo, chi = cand
        # python-fcl per state, least lower bound first, while a candidate can beat the state's minimum
        for i in np.lexsort((clo, cs)):
            n = cs[i]
            if clo[i] >= cur[n]:
                continue
            v, d = self._exact_pair(int(cp[i]), F[n], chi[i], clo[i])
            if v < cur[n]:
                cur[n], arg[n], dist[n] = v, cp[i], d
        return [(float(cur[n]), self._pair_names(int(arg[n])) if arg[n] >= 0 else self._static_pair, float(dist[n]))
                for n in range(Q.shape[0])]

    def _search(self, F: np.ndarray, per_state: bool, Q: np.ndarray | None = None):
        """(best, arg, (cs, cp, clo, chi)): per state the least value decided without python-fcl and its
        column (+inf, -1 if none), and the candidates python-fcl must decide (state, column, lower and
        upper bound), those whose lower bound is below the minimum (the state's, or over all states).
        ``Q``, the frames' joint states, lets the search over all states carry each pair's bound from
        state to state. The reference decides nothing: every pair of every state is a candidate."""
        if self.compiled:
            Q = kernel_input(Q) if Q is not None else np.zeros((0, 6))
            best, arg, *cand = kernels.clearance_search(F, *self._kargs, FCL_BAND_M, self._static_clear, per_state,
                                                        Q, self._rho, self._pair_rho)
            return best, arg, cand
        lb, ub, _ = self._bounds(F, full=True)
        n, P = lb.shape
        cand = (np.repeat(np.arange(n), P), np.tile(np.arange(P), n), lb.ravel(), ub.ravel())
        return np.full(n, np.inf), np.full(n, -1, np.int64), cand

    def min_clearance(self, Q, frames=None) -> tuple[float, int, tuple[str, str]]:
        """Exact minimum clearance over all states of Q, (value, state index, pair), for the price of
        the pairs whose lower bounds could hold it: python-fcl is asked, least lower bound first, only
        while a candidate pair can go below the minimum found."""
        Q, F = self._given(Q, frames)
        best, arg, (cs, cp, clo, chi) = self._search(F, per_state=False, Q=Q)
        n = int(np.argmin(best)) if best.size else 0
        if best.size and best[n] < self._static_clear:
            value, pair = float(best[n]), self._pair_names(int(arg[n]))
        else:
            value, n, pair = self._static_clear, 0, self._static_pair
        for i in np.argsort(clo, kind="stable"):
            if clo[i] >= value:
                break
            v, _ = self._exact_pair(int(cp[i]), F[cs[i]], chi[i], clo[i])
            if v < value:
                value, n, pair = v, int(cs[i]), self._pair_names(int(cp[i]))
        return float(value), n, pair

    def _exact_pair(self, p: int, Fn: np.ndarray, ub: float = math.inf, lb: float = -math.inf) -> tuple[float, float]:
        """(clearance, distance) of pair column p: the exact value (signed_distance), kept within the
        pair's clearance bounds [lb, ub].

        The upper cap matters: python-fcl's GJK overestimates capsule distances by up to ~1.5e-3 relative
        (0.26 mm at 0.17 m, against an exact segment distance and brute-force surface sampling),
        so a free verdict needs python-fcl *and* the upper bound to clear the margin. The lower one
        matters for a cylinder in contact, whose depth is an estimate (collision_models.geometry) that
        may go below the enclosing capsule's exact value; held at that bound, every value is at least
        its lower bound, which the branch and bound over lower bounds relies on."""
        mg = self._margin[p]
        k2 = self._col_k2[p]
        if p < self._n_e:
            d = self._fcl_pair_distance(self._col_k[p], self._em[p], Fn)
        else:
            d = self._fcl_pair_distance(self._col_k[p], None, Fn, k2=k2)
        d = max(min(d, ub + mg), lb + mg)
        return d - mg, d

    def _pair_names(self, p: int) -> tuple[str, str]:
        if p < self._n_e:
            return self._mov[self._ek[p]].name, self.scene.bodies[self._em[p]].name
        return self._mov[self._col_k[p]].name, self._mov[self._col_k2[p]].name

    def displacement_bound(self, q0, q1) -> float:
        """Upper bound (m) on how far any point of any moving body travels on the straight joint path q0 -> q1."""
        dq = np.abs(np.asarray(q1, float) - np.asarray(q0, float))
        return float(np.max(self._rho @ dq))

    def motion_valid(self, q0, q1) -> bool:
        """True when the straight joint-space segment q0 -> q1 keeps every margin (docs/SCENE.md)."""
        q0 = np.asarray(q0, float); q1 = np.asarray(q1, float)
        if not self.compiled:
            return self._motion_valid_resolved(q0, q1)
        code, t, cols, lo, hi = motion_kernels.motion_check(kernel_input(q0), kernel_input(q1), *self._motion_kargs)
        if code < 2:
            return code == 0
        if code == 3:  # more close calls than the kernel keeps: the reference decides them all
            return self._motion_valid_resolved(q0, q1)
        # the kernel's samples are free but for close calls: python-fcl decides each (its state, its pair)
        F = self._frames(q0 + t[:, None] * (q1 - q0))
        return all(self._exact_pair(int(p), F[n], hi[n], lo[n])[0] >= 0 for n, p in enumerate(cols))

    def _motion_valid_resolved(self, q0: np.ndarray, q1: np.ndarray) -> bool:
        """The motion check in Python (the compiled one's reference), python-fcl for every close call."""
        Dk = self._rho @ np.abs(q1 - q0)  # per moving body: how far any of its points can travel
        Dk[self._static] = 0.0
        D = float(Dk.max())
        m = max(1, math.ceil(D / COARSE_STEP_M))
        t = np.linspace(0.0, 1.0, m + 1)
        Q = q0 + t[:, None] * (q1 - q0)
        F = self._frames(Q)
        lb, ub, status = self._bounds(F, full=False)
        if status.any() and self._resolve(F, lb, ub, status).any():
            return False
        # coverage per pair: the two ends' clearances must exceed what the pair can close in between;
        # an interval they do not cover is halved until covered or at most max_step_m long
        rate = self._pair_rho @ np.abs(q1 - q0)
        todo = [(t[i], lb[i], t[i + 1], lb[i + 1], False) for i in range(m - 1, -1, -1)]
        while todo:
            ta, la, tb, lb_b, halved = todo.pop()
            if np.all(la + lb_b >= rate * (tb - ta)) or (halved and D * (tb - ta) <= self.max_step_m):
                continue
            tm = 0.5 * (ta + tb)
            Fm = self._frames((q0 + tm * (q1 - q0))[None])
            lm, um, sm = self._bounds(Fm, full=False)
            if sm[0] and self._resolve(Fm, lm, um, sm)[0]:
                return False
            todo += [(tm, lm[0], tb, lb_b, True), (ta, la, tm, lm[0], True)]
        return True

    def edges_valid(self, Q0, Q1) -> np.ndarray:
        """(M,) bool: ``motion_valid`` of each straight joint segment Q0[e] -> Q1[e] ((M, 6) each), the
        compiled checks of all edges in one call (a path's edges, a Cartesian segment's steps); an edge
        that needs python-fcl takes ``motion_valid``'s resolving path."""
        Q0, Q1 = _states(Q0), _states(Q1)
        if Q0.shape != Q1.shape:
            raise InvalidInput(f"edge starts and ends must have the same shape, got {Q0.shape} and {Q1.shape}", field="joints")
        if not self.compiled:
            return np.array([self.motion_valid(a, b) for a, b in zip(Q0, Q1)], bool)
        codes = motion_kernels.motion_checks(kernel_input(Q0), kernel_input(Q1), *self._motion_kargs)
        out = codes == 0
        for e in np.nonzero(codes >= 2)[0]:  # close calls: python-fcl decides them
            out[e] = self.motion_valid(Q0[e], Q1[e])
        return out

    def region_distances(self, Q, frames=None, near_m: float | None = None) -> dict[str, np.ndarray]:
        """Per user region, a lower bound (exact for capsule/sphere bodies) on the signed distance
        from the gripper and any attached object to that region's bodies, (N,) each, metres.

        ``near_m``: only whether a distance is below it matters to the caller (a speed limit's
        "near"): every value below it is the same as without it, and a value at or above it may be a
        looser lower bound (still at or above it), which spares the exact distances of far bodies."""
        Q = _states(Q)
        cutoff = math.inf if near_m is None else float(near_m)
        if self.compiled:
            F = self._given(Q, frames)[1] if frames is not None else np.zeros((0, 8, 4, 4))
            D = kernels.region_distances(F, kernel_input(Q), self.kin._fixed, self.kin._tcp, self._mf, self._ma, self._mb,
                                         self._mr, self._mhalf, self._rho, *self._region_kargs, cutoff)
            return dict(zip(self._region_names, D))
        Q, F = self._given(Q, frames)
        world = self._region_kargs[3:-1]  # the world bodies' tables: box flags, segments, radii, box centres, axes, halves
        return reference.region_distances(F, self._mf, self._ma, self._mb, self._mr, self._tool_k, self._region_bodies, *world)

    @property
    def pair_counts(self) -> dict[str, int]:
        return {"world": int(self._ek.size), "self": int(self._sa.size)}


def _states(Q) -> np.ndarray:
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    if Q.shape[-1] != 6:
        raise InvalidInput(f"joint states need 6 values each, got shape {Q.shape}", field="joints")
    return Q


__all__ = ["CollisionChecker", "ContactReport", "AttachedObject", "MAX_STEP_M", "FCL_BAND_M", "SELF_MARGIN_M"]
