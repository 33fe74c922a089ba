"""Compiled geometry kernels (planner/kernels/geometry.py, motion.py) and the compiled CollisionChecker, held
against independent oracles: pinocchio for FK, brute-force surface sampling and a convex
minimization for distances, python-fcl over every arm body (link_base and link1 included, placed
by pinocchio at each state) for verdicts and clearances, on every shipped scene."""

from __future__ import annotations

import math
import zlib
from pathlib import Path

import fcl
import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import lsq_linear, minimize_scalar
from scipy.spatial import cKDTree

from collision_models.arm import load_arm_shapes
from collision_models.geometry import segment_distance as reference_segseg
from collision_models.spec import BodySpec, SceneSpec
from core.errors import InvalidInput, SceneError
from core.poses import Pose
from planner.collision import FCL_BAND_M, SELF_MARGIN_M, AttachedObject, CollisionChecker
from planner.kernels import geometry as kg
from planner.kernels import motion as km
from planner.kinematics import Kinematics
from planner.robot_model import RobotModel
from planner.scene import Scene
from tests.planner.surfaces import box_surface_local

ROBOT = RobotModel.default()
LO, HI = np.array(ROBOT.limits.lower), np.array(ROBOT.limits.upper)
SCENES = sorted(p.stem for p in (Path(__file__).parents[2] / "collision_models" / "scenes").glob("*.yaml"))
DREQ = fcl.DistanceRequest(enable_signed_distance=True)


def _fcl_tol(d: float) -> float:
    """How far python-fcl's GJK may overestimate a signed distance d between a capsule and a box or a
    cylinder: ~1.5e-3 relative in general, up to ~2 % seen here against the exact distance (a
    capsule beside a box, 1.1 mm at 0.05 m)."""
    return 1e-4 + 0.03 * abs(d)


# -- FK ----------------------------------------------------------------------------------------------
def test_compiled_frames_equal_pinocchio():
    kin = Kinematics(ROBOT)
    model, data = ROBOT.pin_model, ROBOT.pin_model.createData()
    Q = np.random.default_rng(1).uniform(LO, HI, (300, 6))
    F = kin.frames_batch(Q)
    assert F.shape == (300, 8, 4, 4)
    names = [f"link{i}" for i in range(1, 7)] + ["tcp"]
    for n, q in enumerate(Q):
        pin.framesForwardKinematics(model, data, q)
        assert np.array_equal(F[n, 0], np.eye(4))
        for j, name in enumerate(names, start=1):
            assert np.abs(F[n, j] - data.oMf[model.getFrameId(name)].homogeneous).max() < 1e-12, name
    assert np.abs(F[:, 1:] - kin.link_frames_batch(Q)).max() < 1e-12


# -- distances -------------------------------------------------------------------------------------
def _box_surface(c, R, h, n=60):
    return box_surface_local(h, n) @ R.T + c


def _random_rotation(rng):
    q = rng.normal(size=4)
    return Pose((0, 0, 0), tuple(q / np.linalg.norm(q))).matrix()[:3, :3]


def _seg_box(a, b, c, R, h):
    ex, gap, ub = kg.seg_box(*a, *b, c[None], R[None], h[None], 0, np.empty(8))
    return ex, gap, ub


def test_segment_box_distance_against_brute_force_surface_sampling():
    rng = np.random.default_rng(3)
    compared = 0
    for _ in range(150):
        c, R, h = rng.uniform(-0.2, 0.2, 3), _random_rotation(rng), rng.uniform(0.01, 0.25, 3)
        a = c + rng.normal(0, 0.35, 3)
        b = a + rng.normal(0, 0.2, 3)
        exact, gap, ub = _seg_box(a, b, c, R, h)
        seg = a + np.linspace(0, 1, 400)[:, None] * (b - a)
        # inside the box the distance is 0: a segment point strictly inside means touching
        local = (seg - c) @ R
        if (np.abs(local) < h).all(axis=1).any():
            assert exact == 0.0
            continue
        brute = float(cKDTree(_box_surface(c, R, h)).query(seg)[0].min())
        spacing = 2 * h.max() / 59 + np.linalg.norm(b - a) / 399
        assert exact <= brute + 1e-12
        assert brute - exact <= spacing
        assert gap <= exact + 1e-12 and exact <= ub + 1e-12
        compared += 1
    assert compared > 100


def _box_object(c, R, h):
    return fcl.CollisionObject(fcl.Box(*(2 * np.asarray(h))), fcl.Transform(np.ascontiguousarray(R), np.asarray(c, float)))


def _box_box(ca, Ra, ha, cb, Rb, hb):
    return kg.box_box(ca[None], Ra[None], ha[None], 0, cb[None], Rb[None], hb[None], 0, np.empty(8))


def _box_box_lsq(ca, Ra, ha, cb, Rb, hb) -> float:
    """Independent distance of two boxes: min |ca + Ra u - cb - Rb v| over |u| <= ha, |v| <= hb, a
    bounded-variable least-squares problem (0 when they intersect)."""
    lim = np.r_[ha, hb]
    res = lsq_linear(np.hstack([Ra, -Rb]), cb - ca, bounds=(-lim, lim), method="bvls", tol=1e-14)
    return float(np.sqrt(2 * res.cost))


def test_box_box_distance_against_python_fcl_and_brute_force_surface_sampling():
    """Separated boxes: the bounded least-squares distance and python-fcl's to 1e-9 m, and the least distance
    from box A's sampled surface to box B (a dense upper bound) within the sampling spacing.
    Intersecting boxes: minus the penetration depth, python-fcl's signed distance to 1e-9 m and never
    below the least projection overlap over 2,000 random directions (each an upper bound of the
    depth). The gap is a lower bound of the distance throughout."""
    rng = np.random.default_rng(13)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    separated = penetrating = 0
    for _ in range(600):
        ca, cb = rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.3, 0.3, 3)
        Ra, Rb = _random_rotation(rng), _random_rotation(rng)
        ha, hb = rng.uniform(0.005, 0.25, 3), rng.uniform(0.005, 0.25, 3)
        if rng.random() < 0.2:
            Rb = Ra.copy()  # parallel edges: no cross-product axis
        d, gap = _box_box(ca, Ra, ha, cb, Rb, hb)
        f = fcl.distance(_box_object(ca, Ra, ha), _box_object(cb, Rb, hb), DREQ, fcl.DistanceResult())
        assert gap <= d + 1e-12
        assert d == pytest.approx(f, abs=1e-9)
        if d > 0:
            assert d == pytest.approx(_box_box_lsq(ca, Ra, ha, cb, Rb, hb), abs=1e-9)
            pts = _box_surface(ca, Ra, ha, 40)
            local = np.abs((pts - cb) @ Rb) - hb
            brute = float(np.linalg.norm(np.maximum(local, 0.0), axis=1).min())
            assert d <= brute + 1e-12 and brute - d <= 2 * ha.max() / 39
            separated += 1
        else:
            ext_a = np.abs(dirs @ Ra) @ ha
            ext_b = np.abs(dirs @ Rb) @ hb
            overlap = ext_a + ext_b - np.abs(dirs @ (cb - ca))
            assert -d <= overlap.min() + 1e-12
            penetrating += 1
    assert separated > 200 and penetrating > 50


def test_box_box_lazy_gap_skips_only_far_pairs():
    rng = np.random.default_rng(14)
    for _ in range(100):
        ca, cb = rng.uniform(-0.5, 0.5, 3), rng.uniform(-0.5, 0.5, 3)
        Ra, Rb, ha, hb = _random_rotation(rng), _random_rotation(rng), rng.uniform(0.01, 0.2, 3), rng.uniform(0.01, 0.2, 3)
        d, gap = _box_box(ca, Ra, ha, cb, Rb, hb)
        dl, gl = kg.box_box(ca[None], Ra[None], ha[None], 0, cb[None], Rb[None], hb[None], 0, np.empty(8), 0.05)
        assert (dl, gl) == (d, gap) if gap <= 0.05 else (dl == np.inf and 0.05 < gl <= gap)


def _convex_distance(seg, other):
    """Independent exact distance: the distance from a + t (b - a) to a segment or a box is convex in
    t (a distance to a convex set along a line), so a bounded scalar minimization finds its minimum."""
    a, b = seg
    if other[0] == "box":
        _, c, R, h = other
        to = lambda x: np.linalg.norm(np.maximum(np.abs(R.T @ (x - c)) - h, 0.0))
    else:
        _, p0, p1 = other
        d = p1 - p0
        dd = float(d @ d)
        to = lambda x: np.linalg.norm(x - (p0 + (min(max(float((x - p0) @ d) / dd, 0.0), 1.0) if dd > 0 else 0.0) * d))
    f = lambda t: float(to(a + t * (b - a)))
    r = minimize_scalar(f, bounds=(0.0, 1.0), method="bounded", options={"xatol": 1e-12})
    return min(r.fun, f(0.0), f(1.0))


def test_segment_distances_against_convex_minimization_and_python_fcl():
    rng = np.random.default_rng(4)
    for _ in range(120):
        a, b = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
        p0, p1 = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
        if rng.random() < 0.2:
            p1 = p0.copy()  # a sphere
        d = kg.segseg(*a, *b, *p0, *p1)
        assert d == pytest.approx(_convex_distance((a, b), ("seg", p0, p1)), abs=1e-7)
        c, R, h = rng.uniform(-0.2, 0.2, 3), _random_rotation(rng), rng.uniform(0.02, 0.3, 3)
        ex, _, _ = _seg_box(a, b, c, R, h)
        assert ex == pytest.approx(_convex_distance((a, b), ("box", c, R, h)), abs=1e-7)
        # against python-fcl, capsules of radius r around the segments
        r1, r2 = 0.03, 0.02
        if d > r1 + r2 + 1e-3:
            assert abs((d - r1 - r2) - _fcl_capsules(a, b, r1, p0, p1, r2)) <= _fcl_tol(d)


def _capsule_object(a, b, r):
    a, b = np.asarray(a, float), np.asarray(b, float)
    L = float(np.linalg.norm(b - a))
    if L <= 1e-12:
        return fcl.CollisionObject(fcl.Sphere(r), fcl.Transform((a + b) / 2))
    u = (b - a) / L
    # the rotation taking z to u: quaternion (1 + z.u, z x u), normalized
    q = np.array([1.0 + u[2], -u[1], u[0], 0.0]) if u[2] > -1 + 1e-9 else np.array([0.0, 1.0, 0.0, 0.0])
    return fcl.CollisionObject(fcl.Capsule(r, L), fcl.Transform(q / np.linalg.norm(q), (a + b) / 2))


def _fcl_capsules(a, b, r1, p0, p1, r2):
    return fcl.distance(_capsule_object(a, b, r1), _capsule_object(p0, p1, r2), DREQ, fcl.DistanceResult())


# -- the checker against python-fcl over every arm body ------------------------------------------
class BruteForce:
    """python-fcl over every pair the ACM leaves, arm bodies placed by pinocchio at each state
    (link_base at the identity, link1 at the state's joint-1 angle). python-fcl errs by up to 10 %
    between capsule end caps facing each other (2.7 mm at 26 mm, link_base - link2), so separated
    capsule/sphere pairs take the numpy reference's closed-form segment distance instead."""

    def __init__(self, scene: Scene, objects=None):
        self.scene = scene
        self.shapes = load_arm_shapes()
        self.model, self.data = ROBOT.pin_model, ROBOT.pin_model.createData()
        self.fids = {s.parent: self.model.getFrameId(s.parent) for s in self.shapes if s.parent != "link_base"}
        self.world = list(objects or scene.fcl_objects)
        self.margin = np.array([b.margin_m for b in scene.bodies])
        self.names = [b.name for b in scene.bodies]
        self.centre = np.array([b.T[:3, 3] for b in scene.bodies]).reshape(-1, 3)
        self.radius = np.array([_bounding_radius(b.shape, b.size) for b in scene.bodies])
        # segments of capsule/sphere bodies (radius +inf for boxes and cylinders: python-fcl's)
        seg = [_world_segment(b) or (np.zeros(3), np.zeros(3), math.inf) for b in scene.bodies]
        self.w0 = np.array([x[0] for x in seg]).reshape(-1, 3)
        self.w1 = np.array([x[1] for x in seg]).reshape(-1, 3)
        self.wr = np.array([x[2] for x in seg])
        K = len(self.shapes)
        env = [(k, i) for k in range(K) for i, n in enumerate(self.names) if not scene.allowed(self.shapes[k].link, n)]
        slf = [(k, j) for k in range(K) for j in range(k + 1, K)
               if self.shapes[k].link != self.shapes[j].link and not scene.allowed(self.shapes[k].link, self.shapes[j].link)]
        self.env = env
        self.pk = np.array([k for k, _ in env] + [k for k, _ in slf], int)
        self.pj = np.array([i for _, i in env] + [j for _, j in slf], int)  # world body, or moving body (self)
        self.n_env = len(env)
        self.pmargin = np.r_[self.margin[self.pj[:self.n_env]], np.full(len(slf), SELF_MARGIN_M)]

    def bodies(self, q):
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, float))
        out = []
        for s in self.shapes:
            T = np.eye(4) if s.parent == "link_base" else self.data.oMf[self.fids[s.parent]].homogeneous
            out.append((T[:3, :3] @ np.asarray(s.a) + T[:3, 3], T[:3, :3] @ np.asarray(s.b) + T[:3, 3], s.radius))
        return out

    def clearance(self, q, cutoff=math.inf, links=None):
        """(min clearance, pair, that pair's distance) over the pairs whose bounding spheres come within
        ``cutoff`` (only the world pairs of the arm bodies ``links``, if given)."""
        caps = self.bodies(q)
        A = np.array([c[0] for c in caps]); B = np.array([c[1] for c in caps]); r = np.array([c[2] for c in caps])
        C, half = (A + B) / 2, np.linalg.norm(B - A, axis=1) / 2 + r
        other_c = np.r_[self.centre[self.pj[:self.n_env]], C[self.pj[self.n_env:]]]
        other_r = np.r_[self.radius[self.pj[:self.n_env]], half[self.pj[self.n_env:]]]
        sphere = np.linalg.norm(C[self.pk] - other_c, axis=1) - half[self.pk] - other_r - self.pmargin
        keep = sphere <= cutoff
        if links is not None:
            keep &= (np.arange(len(self.pk)) < self.n_env) & np.isin([self.shapes[k].link for k in self.pk], links)
        cand = np.nonzero(keep)[0]
        if cand.size == 0:
            return math.inf, None, math.inf
        # capsule/sphere pairs: the closed-form segment distance, all at once
        env = cand < self.n_env
        jj = self.pj[cand]
        P2 = np.where(env[:, None], self.w0[np.where(env, jj, 0)], A[np.where(env, 0, jj)])
        Q2 = np.where(env[:, None], self.w1[np.where(env, jj, 0)], B[np.where(env, 0, jj)])
        r2 = np.where(env, self.wr[np.where(env, jj, 0)], r[np.where(env, 0, jj)])
        axes = reference_segseg(A[self.pk[cand]], B[self.pk[cand]], P2, Q2)
        values = axes - r[self.pk[cand]] - r2
        objs = {}
        for t, p in enumerate(cand):
            if np.isfinite(r2[t]):
                continue  # capsule/sphere: the closed form (python-fcl's EPA can hang where the axes meet)
            k, j = self.pk[p], self.pj[p]
            ok = objs.get(k) or objs.setdefault(k, _capsule_object(*caps[k]))
            other = self.world[j] if p < self.n_env else (objs.get(j) or objs.setdefault(j, _capsule_object(*caps[j])))
            values[t] = fcl.distance(ok, other, DREQ, fcl.DistanceResult())
        values -= self.pmargin[cand]
        t = int(np.argmin(values))
        p = cand[t]
        k, j = self.pk[p], self.pj[p]
        pair = (self.shapes[k].link, self.names[j] if p < self.n_env else self.shapes[j].link)
        return float(values[t]), pair, float(values[t] + self.pmargin[p])


def _world_segment(body):
    if body.shape == "sphere":
        return body.T[:3, 3], body.T[:3, 3], body.size[0]
    if body.shape == "capsule":
        half = body.T[:3, 2] * body.size[1] / 2
        return body.T[:3, 3] - half, body.T[:3, 3] + half, body.size[0]
    return None


def _bounding_radius(shape, size):
    s = [float(v) for v in size]
    if shape == "box":
        return 0.5 * math.sqrt(s[0] ** 2 + s[1] ** 2 + s[2] ** 2)
    if shape == "sphere":
        return s[0]
    return s[0] + 0.5 * s[1]  # capsule; encloses a cylinder too


def _agree(c_checker: float, c_fcl: float, collide: bool, valid: bool, where, penetrating: bool = False):
    """The checker's state verdict and clearance against python-fcl brute force. Where the closest
    pair (the checker's or python-fcl's) penetrates, only the verdict is compared: the depths may
    differ (python-fcl's EPA here; in the checker the closed form for spheres/capsules and
    fcl.collide's contact depth for cylinders, where EPA can hang: collision_models.geometry)."""
    assert collide == (not valid), where
    if penetrating:
        assert collide and c_checker < 0 and c_fcl < 0, where
        return
    # never above python-fcl's value, but for the GJK tolerance between two python-fcl requests (the
    # checker's and this test's: seen 3.7 um apart on a gripper-cylinder pair, jar scene, 10,000 states)
    assert c_checker <= c_fcl + 1e-5, where
    assert c_fcl - c_checker <= _fcl_tol(abs(c_fcl) + 0.05), where  # + the largest margin: a distance
    if c_fcl < 0:
        assert collide, where
    if c_fcl > 2 * FCL_BAND_M:
        assert not collide, where


@pytest.mark.parametrize("n_states", [400, pytest.param(10_000, marks=pytest.mark.slow)])
@pytest.mark.parametrize("name", SCENES)
def test_compiled_checker_agrees_with_python_fcl_on_random_states(name, n_states):
    """Every shipped scene: 400 states in ``make test``, 10,000 in ``make test-long`` (python-fcl
    brute force costs about 1 ms a state here)."""
    checker = CollisionChecker(name)
    brute = BruteForce(checker.scene)
    Q = np.random.default_rng(zlib.crc32(name.encode()) + n_states).uniform(LO, HI, (n_states, 6))
    reps = checker.check_many(Q)
    valid = checker.states_valid(Q)
    clear = np.array([r.min_clearance_m for r in reps])
    assert ((clear < 0) == ~valid).all()
    for n in range(len(Q)):
        # a pair whose bounding-sphere bound (a true lower bound) is above the checker's minimum cannot
        # hold a lower value, and the checker's own closest pair is below the cutoff
        c_fcl, pair, d_fcl = brute.clearance(Q[n], cutoff=clear[n] + 1e-4)
        _agree(clear[n], c_fcl, reps[n].collision, valid[n], (name, n, reps[n].closest, pair),
               penetrating=min(reps[n].distance_m, d_fcl) < 0)
    # the numpy reference: same verdicts, and the compiled clearance never above it
    ref = CollisionChecker(name, compiled=False)
    assert (ref.states_valid(Q[:2000]) == valid[:2000]).all()
    c_ref = ref.clearances(Q[:200])
    assert (clear[:200] <= c_ref + 1e-12).all()
    assert (c_ref - clear[:200]).max() < FCL_BAND_M  # the reference caps python-fcl's box values less tightly


def test_compiled_clearance_is_exact_where_the_pair_is_exact():
    """The closest pair's value against the independent convex minimization, to 0.001 mm."""
    checker = CollisionChecker("default")
    brute = BruteForce(checker.scene)
    rng = np.random.default_rng(7)
    Q = rng.uniform(LO, HI, (400, 6))
    shapes = {s.link: k for k, s in enumerate(brute.shapes)}
    kinds, compared = set(), 0
    for q in Q:
        rep = checker.check(q)
        a, b = rep.closest
        if b not in checker.scene.index or abs(rep.min_clearance_m) <= FCL_BAND_M or rep.distance_m <= 0:
            continue
        body = checker.scene.body(b)
        if body.shape == "cylinder":
            continue
        caps = brute.bodies(q)
        seg = caps[shapes[a]][:2]
        if body.shape == "box":
            other = ("box", body.T[:3, 3], body.T[:3, :3], np.asarray(body.size) / 2)
            r_other = 0.0
        else:
            half = 0.0 if body.shape == "sphere" else body.size[1] / 2
            other = ("seg", body.T[:3, 3] - body.T[:3, 2] * half, body.T[:3, 3] + body.T[:3, 2] * half)
            r_other = body.size[0]
        d = _convex_distance(seg, other) - caps[shapes[a]][2] - r_other
        assert rep.distance_m == pytest.approx(d, abs=1e-6), (a, b)
        kinds.add(body.shape)
        compared += 1
    assert "box" in kinds and compared >= 30


# -- attached boxes (issue 13): exact in the kernel, python-fcl only in the band ---------------------
@pytest.mark.parametrize("name", ["default", "closet", "shelf", "kitchen"])
def test_attached_box_pairs_are_exact_against_independent_oracles(name, monkeypatch):
    """A carried box (the hanger, the phone, placed by pinocchio) against world boxes, world
    capsules/spheres and arm capsules: the kernel's value is exact wherever the pair is not touching
    (a capsule: while its axis is apart from the box): box-box equals the bounded least-squares
    distance to 1e-9 m (python-fcl's GJK was 0.17 mm off at 0.5 m here, so it is the oracle only for
    intersecting boxes), capsule-box the convex minimization along the capsule's axis to 1e-7 m
    (python-fcl's GJK is 6 mm off on a phone 0.15 m from link 5). In
    contact the bounds still bracket the oracle's value, and the checker asks python-fcl only for
    pairs within the band."""
    kin = Kinematics(ROBOT)
    objects = (AttachedObject.named("hanger"), AttachedObject.named("phone"))
    checker = CollisionChecker(name, attached=objects[:1]).with_attached(objects[1])
    brute = BruteForce(checker.scene)
    shapes = {s.link: k for k, s in enumerate(brute.shapes)}
    Q = np.random.default_rng(zlib.crc32(name.encode()) + 5).uniform(LO, HI, (120, 6))
    lb, ub, _ = checker._bounds(checker.frames(Q), full=True)
    seen = {4: 0, 5: 0, "self": 0}
    for n, q in enumerate(Q):
        caps = brute.bodies(q)
        boxes = {o.name: kin.tcp(q) @ o.pose.matrix() for o in objects}
        half = {o.name: np.asarray(o.size) / 2 for o in objects}
        for p in range(lb.shape[1]):
            a, b = checker._pair_names(p)
            kind = int(checker._ekind[p]) if p < checker._n_e else ("self" if checker._skind[p - checker._n_e] == 2 else None)
            if kind not in seen:
                continue
            T = boxes[a if kind != "self" else b]
            box = ("box", T[:3, 3], T[:3, :3], half[a if kind != "self" else b])
            if kind == 4:
                wb = checker.scene.body(b)
                f = _box_box_lsq(*box[1:], wb.T[:3, 3], wb.T[:3, :3], np.asarray(wb.size) / 2)
                tol = 1e-9
                if f <= 1e-9:  # intersecting: python-fcl's signed distance (EPA)
                    f = fcl.distance(_box_object(*box[1:]), checker.scene.fcl_objects[checker._em[p]], DREQ, fcl.DistanceResult())
                    tol = 1e-6
            else:
                p0, p1, r = _world_segment(checker.scene.body(b)) if kind == 5 else caps[shapes[a]]
                f = _convex_distance((np.asarray(p0), np.asarray(p1)), box) - r
                tol = 1e-7
            d, d_hi = lb[n, p] + checker._margin[p], ub[n, p] + checker._margin[p]
            if kind == 4 or f > -r:  # (an axis inside the box: the oracle gives -r, not the depth)
                assert d <= f + tol and d_hi >= f - tol, (name, n, a, b, d, d_hi, f)
            if f > 1e-6 if kind != 4 else abs(f) > 1e-6:
                assert lb[n, p] == ub[n, p] and abs(d - f) <= tol, (name, n, a, b, d, f)
                seen[kind] += 1
    assert min(seen.values()) > 100, seen
    calls = []
    exact_pair = CollisionChecker._exact_pair
    monkeypatch.setattr(CollisionChecker, "_exact_pair",
                        lambda self, p, Fn, hi=math.inf, lo=-math.inf: calls.append((lo, hi)) or exact_pair(self, p, Fn, hi, lo))
    free = Q[checker.states_valid(Q)]
    checker.min_clearance(free)
    checker.check_many(free)
    assert all(lo < hi or abs(lo) <= FCL_BAND_M for lo, hi in calls)  # an exact value outside the band: never


# -- random worlds (issue 15) ------------------------------------------------------------------------
def _world(bodies) -> Scene:
    specs = tuple(BodySpec(f"{shape}{i}", shape, tuple(size), Pose.from_dict({"position": list(pos), "rpy": list(rpy)}),
                           margin, "environment") for i, (shape, size, pos, rpy, margin) in enumerate(bodies))
    return Scene(SceneSpec("random", specs, Pose((0, 0, 0), (1, 0, 0, 0)), frame="base"))


# -- hand-written worlds -----------------------------------------------------------------------------
def _box_world(name, size, position):
    return _world([("box", size, position, (0, 0, 0), 0.01)])


def test_bench_top_just_under_the_base_is_a_valid_world():
    """A bench top at z = -0.08 under the base (link 1 once tested 0.267 m too low there)."""
    scene = _box_world("bench", (1.2, 0.9, 0.04), (0.2, 0.0, -0.10))
    checker = CollisionChecker(scene)
    assert checker._static_pair == ("link_base", "box0")
    assert checker._static_clear == pytest.approx(0.08 - 0.065 - 0.01, abs=1e-9)
    home = np.array([0.0, -0.5, -1.0, 0.0, 1.5, 0.0])
    assert checker.is_valid(home) and checker.check(home).min_clearance_m > 0
    Q = np.random.default_rng(2).uniform(LO, HI, (400, 6))
    valid = checker.states_valid(Q)
    assert valid.sum() > 50
    free = Q[valid]
    assert any(checker.motion_valid(home, q) for q in free[:20])
    brute = BruteForce(scene)
    for q in free[:40]:
        assert brute.clearance(q)[0] >= -1e-6


@pytest.mark.parametrize("compiled", [True, False])
def test_box_at_the_shoulder_is_refused_naming_link1(compiled):
    scene = _box_world("shoulder", (0.05, 0.05, 0.02), (0.0, 0.09, 0.24))
    with pytest.raises(SceneError) as e:
        CollisionChecker(scene, compiled=compiled)
    assert e.value.code == "invalid_scene"
    assert e.value.detail["arm_link"] == "link1" and e.value.detail["body"] == "box0"
    assert e.value.detail["clearance_mm"] == pytest.approx((0.09 - 0.025 - 0.062 - 0.01) * 1000, abs=0.2)
    assert e.value.to_dict()["error"]["detail"]["field"] == "mount"


def test_warm_compiles_every_kernel():
    kg.warm()
    km.warm()
    for fn in (kg.fk_frames, kg.pair_bounds, kg.clearance_search, km.motion_check, km.motion_checks, kg.region_distances):
        assert fn.signatures


# -- random worlds, property-based (issue 15) ---------------------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_SIZES = {
    "box": st.tuples(*(st.floats(0.02, 0.6),) * 3),
    "sphere": st.tuples(st.floats(0.02, 0.3)),
    "capsule": st.tuples(st.floats(0.02, 0.15), st.floats(0.02, 0.6)),
    "cylinder": st.tuples(st.floats(0.03, 0.2), st.floats(0.04, 0.6)),
}
_BODY = st.sampled_from(sorted(_SIZES)).flatmap(lambda shape: st.tuples(
    st.just(shape), _SIZES[shape],
    st.tuples(st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.floats(-0.5, 1.0)),  # anywhere around the arm (m)
    st.tuples(*(st.floats(-math.pi, math.pi),) * 3),
    st.floats(0.0, 0.03)))


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(bodies=st.lists(_BODY, min_size=1, max_size=5), seed=st.integers(0, 2**31 - 1))
def test_random_worlds_agree_with_python_fcl_for_every_arm_body(bodies, seed):
    """Boxes, spheres, capsules and cylinders anywhere around the arm: the checker's verdict and
    clearance agree with python-fcl brute force over every arm body (link_base and link1 included) on
    random joint states; a world that intersects the static bodies is refused, naming the link, and
    python-fcl confirms that link and body are within the margin."""
    scene = _world(bodies)
    brute = BruteForce(scene)
    try:
        checker = CollisionChecker(scene)
    except SceneError as e:
        link, body = e.detail["arm_link"], e.detail["body"]
        assert link in ("link_base", "link1")
        # link_base and link1 (on the joint-1 axis) are the same solids at every joint value
        c, pair, _ = brute.clearance(np.zeros(6), links=(link,))
        assert c < 0 and pair[1] == body, (c, pair, e.detail)
        return
    Q = np.random.default_rng(seed).uniform(LO, HI, (12, 6))
    reps = checker.check_many(Q)
    valid = checker.states_valid(Q)
    for n, q in enumerate(Q):
        c = reps[n].min_clearance_m
        c_fcl, pair, d_fcl = brute.clearance(q, cutoff=c + 1e-4)
        _agree(c, c_fcl, reps[n].collision, valid[n], (n, reps[n].closest, pair),
               penetrating=min(reps[n].distance_m, d_fcl) < 0)


# -- minimum clearance over many states, motion checks (issue 13) ---------------------------------------
@pytest.mark.parametrize("name", SCENES)
def test_minimum_over_states_is_the_least_state_clearance(name):
    """The search over all states (seeded from every 16th state) gives the least of the per-state
    exact clearances, on random states (deep penetrations included) and on free ones (a stream's
    case), never above the numpy reference's minimum."""
    checker = CollisionChecker(name)
    ref = CollisionChecker(name, compiled=False)
    Q = np.random.default_rng(zlib.crc32(name.encode()) + 13).uniform(LO, HI, (300, 6))
    for states in (Q, Q[checker.states_valid(Q)]):
        per_state = checker.clearances(states)
        value, n, pair = checker.min_clearance(states)
        assert value == pytest.approx(float(per_state.min()), abs=1e-12)
        assert per_state[n] == pytest.approx(value, abs=1e-12) and checker.check(states[n]).closest == pair
        ref_value = ref.min_clearance(states)[0]
        assert value <= ref_value + 1e-12 and ref_value - value < FCL_BAND_M


@pytest.mark.parametrize("name", ["default", "kitchen", "closet", "table"])
def test_minimum_over_a_dense_stream_carries_bounds_without_changing_it(name):
    """A stream's setpoints are millimetres apart, so the search over all states carries each pair's
    bound from state to state (less its closing bound): its minimum, state and pair equal those of
    the per-state exact clearances, and of the search without the joint states (no carrying), also
    carrying a box."""
    rng = np.random.default_rng(zlib.crc32(name.encode()) + 21)
    for checker in (CollisionChecker(name), CollisionChecker(name, attached=(AttachedObject.named("hanger"),))):
        Q = rng.uniform(LO, HI, (3000, 6))
        via = Q[checker.states_valid(Q)][:5]
        stream = np.concatenate([a + np.linspace(0, 1, 600, endpoint=False)[:, None] * (b - a) for a, b in zip(via[:-1], via[1:])])
        value, n, pair = checker.min_clearance(stream)
        per_state = checker.clearances(stream)
        assert value == pytest.approx(float(per_state.min()), abs=1e-12) and per_state[n] == pytest.approx(value, abs=1e-12)
        F = checker.frames(stream)
        plain = kg.clearance_search(F, *checker._kargs, FCL_BAND_M, checker._static_clear, False,
                                    np.zeros((0, 6)), checker._rho, checker._pair_rho)
        carried = kg.clearance_search(F, *checker._kargs, FCL_BAND_M, checker._static_clear, False,
                                      np.ascontiguousarray(stream), checker._rho, checker._pair_rho)
        assert float(carried[0].min()) == float(plain[0].min())
        assert len(carried[2]) <= len(plain[2])  # no more python-fcl candidates


def _edges(checker, rng, n, reach):
    Q = rng.uniform(LO, HI, (20 * n, 6))
    free = Q[checker.states_valid(Q)]
    out = []
    for q0 in free:
        d = rng.uniform(-1, 1, 6)
        q1 = np.clip(q0 + rng.uniform(0.02, reach) * d / np.abs(d).max(), LO, HI)
        if checker.is_valid(q1):
            out.append((q0, q1))
        if len(out) == n:
            break
    return out


@pytest.mark.parametrize("name", SCENES)
def test_compiled_motion_check_agrees_with_the_reference_and_dense_sampling(name):
    """The compiled motion check against the checker's Python path (same bounds, python-fcl for every
    close call) on edges up to 1 rad, and against 400 samples per edge: never free where one collides."""
    checker = CollisionChecker(name)
    edges = _edges(checker, np.random.default_rng(zlib.crc32(name.encode())), 120, 1.0)
    codes = [int(km.motion_check(a, b, *checker._motion_kargs)[0]) for a, b in edges]
    fast = [checker.motion_valid(a, b) for a, b in edges]
    slow = [checker._motion_valid_resolved(a, b) for a, b in edges]  # the Python path
    assert fast == slow
    assert codes.count(0) > len(codes) / 2  # the kernel decides most edges itself
    t = np.linspace(0, 1, 400)[:, None]
    for (a, b), ok in zip(edges, fast):
        if ok:
            assert checker.states_valid(a + t * (b - a)).all()


@pytest.mark.parametrize("name", ["default", "kitchen"])
def test_pairs_the_two_ends_prove_stay_free_along_the_whole_edge(name):
    """What the motion check's active pairs rest on: a pair whose clearance lower bounds at the two
    ends cover its closing bound over the whole edge (L0 + L1 >= rate) keeps its margin at every one
    of 300 states along it (its exact value, where exact), on free edges up to 1 rad; most pairs are
    proved so."""
    checker = CollisionChecker(name)
    edges = _edges(checker, np.random.default_rng(zlib.crc32(name.encode()) + 31), 60, 1.0)
    t = np.linspace(0, 1, 300)[:, None]
    proved = checked = 0
    for a, b in edges:
        ends, _, _ = checker._bounds(checker.frames(np.array([a, b])), full=False)
        ok = ends[0] + ends[1] >= checker._pair_rho @ np.abs(b - a)
        lb, ub, _ = checker._bounds(checker.frames(a + t * (b - a)), full=True)
        exact = (lb == ub) & np.isfinite(lb)
        assert (lb[:, ok][exact[:, ok]] >= -1e-12).all()
        proved += int(ok.sum())
        checked += ok.size
    assert proved > 0.6 * checked


def test_motion_check_leaves_only_its_close_calls_to_python_fcl():
    """Edges whose samples come within the band of a margin: the kernel records each such (state on
    the edge, pair) with the bounds of that state (recomputed here from its frames), python-fcl's value
    lies within them, and the verdict python-fcl gives them is the Python reference path's; so is the
    verdict of an edge with more close calls than the kernel keeps (code 3: the reference decides)."""
    checker = CollisionChecker("default")
    edges = _edges(checker, np.random.default_rng(17), 1000, 0.6)
    seen = {2: 0, 3: 0}
    for a, b in edges:
        code, t, cols, lo, hi = km.motion_check(a, b, *checker._motion_kargs)
        if code < 2:
            continue
        seen[int(code)] += 1
        assert checker.motion_valid(a, b) == checker._motion_valid_resolved(a, b)
        if code == 3:
            continue
        assert ((t >= 0) & (t <= 1)).all() and (lo <= FCL_BAND_M).all() and (hi >= -FCL_BAND_M).all()
        F = checker.frames(a + t[:, None] * (b - a))
        lb, ub, _ = checker._bounds(F, full=True)
        for n, p in enumerate(cols):
            assert lo[n] == pytest.approx(lb[n, p], abs=1e-9) and hi[n] == pytest.approx(ub[n, p], abs=1e-9)
            k2 = checker._col_k2[p]
            d = (checker._fcl_pair_distance(checker._col_k[p], checker._em[p], F[n]) if p < checker._n_e
                 else checker._fcl_pair_distance(checker._col_k[p], None, F[n], k2=k2)) - checker._margin[p]
            assert lo[n] - 1e-9 <= d <= hi[n] + _fcl_tol(d + checker._margin[p]), (checker._pair_names(p), lo[n], d, hi[n])
    assert seen[2] >= 5 and seen[3] >= 1, seen


@pytest.mark.parametrize("name", ["default", "kitchen", "closet"])
def test_batched_edge_checks_equal_the_single_edge_checks(name):
    """``edges_valid`` (one compiled call for all edges) gives ``motion_valid``'s verdict on every
    edge, free and colliding ones, with and without a carried box, and a state-sampling oracle never
    finds a collision on an edge it calls free."""
    rng = np.random.default_rng(zlib.crc32(name.encode()) + 9)
    for checker in (CollisionChecker(name), CollisionChecker(name, attached=(AttachedObject.named("hanger"),))):
        edges = _edges(checker, rng, 60, 1.0)
        Q0 = np.array([a for a, _ in edges] + list(rng.uniform(LO, HI, (40, 6))))
        Q1 = np.array([b for _, b in edges] + list(rng.uniform(LO, HI, (40, 6))))
        batched = checker.edges_valid(Q0, Q1)
        single = np.array([checker.motion_valid(a, b) for a, b in zip(Q0, Q1)])
        assert np.array_equal(batched, single)
        assert batched.any() and not batched.all()
        t = np.linspace(0, 1, 200)[:, None]
        for a, b in zip(Q0[batched], Q1[batched]):
            assert checker.states_valid(a + t * (b - a)).all()
    with pytest.raises(InvalidInput):
        checker.edges_valid(Q0[:3], Q1[:2])


def test_pair_closing_bounds_hold_on_small_joint_steps():
    """What the motion check assumes: no pair's exact distance changes by more than its closing bound
    (``_pair_rho`` . |dq|) on a joint step dq; for self pairs that bound counts only the joints
    between the two bodies' frames."""
    checker = CollisionChecker("default")
    rng = np.random.default_rng(11)
    Q0 = rng.uniform(LO, HI, (300, 6))
    dQ = rng.normal(0, 0.05, (300, 6))
    lb0, ub0, _ = checker._bounds(checker.frames(Q0), full=True)
    lb1, ub1, _ = checker._bounds(checker.frames(Q0 + dQ), full=True)
    exact = (lb0 == ub0) & (lb1 == ub1) & np.isfinite(lb0) & np.isfinite(lb1)
    change = np.zeros_like(lb0)
    np.subtract(lb1, lb0, out=change, where=exact)  # only exact values: elsewhere inf - inf
    change = np.abs(change)
    bound = np.abs(dQ) @ checker._pair_rho.T
    assert exact[:, checker._n_e:].mean() > 0.5  # most self pairs are exact capsule pairs
    assert (change <= bound + 1e-12).all()
    # tighter than the sum of both bodies' own displacement bounds for some self pair
    own = np.abs(dQ) @ checker._rho.T
    both = own[:, checker._sa] + own[:, checker._sb]
    assert (bound[:, checker._n_e:] < both - 1e-6).any()
