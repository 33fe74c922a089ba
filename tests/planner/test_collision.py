"""CollisionChecker: verdicts per body group, clearances against brute force, properties,
thin obstacles on edges, attached objects, per-region distances."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.arm import HOME
from core.poses import Pose
from planner import collision_reference
from planner.collision import FCL_BAND_M, AttachedObject, CollisionChecker, ContactReport
from planner.ik import InverseKinematics
from tests.planner.surfaces import box_surface_local
from planner.scene import Scene

PI = math.pi
LO = np.array([-2 * PI, -2.059, -3.927, -2 * PI, -1.693, -2 * PI])
HI = np.array([2 * PI, 2.094, 0.192, 2 * PI, PI, 2 * PI])
HSET = settings(derandomize=True, max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def default():
    return CollisionChecker("default")


@pytest.fixture(scope="module")
def table():
    return CollisionChecker("table")


_IK = InverseKinematics()


def _solutions(scene: Scene, pos, rpy):
    T = scene.to_base(Pose.from_dict({"position": list(pos), "rpy": list(rpy)}).matrix())
    return [s.q for s in _IK.solve_all(_IK.tcp_to_flange(T)).solutions]


def _group(checker, name):
    sc = checker.scene
    return sc.body(name).group if name in sc.index else "arm"


# -- known configurations per group -------------------------------------------------------------
def test_home_is_free_everywhere_and_report_format(default):
    rep = default.check(HOME)
    assert isinstance(rep, ContactReport) and not rep.collision and rep.min_clearance_m >= 0
    d = rep.to_dict()
    assert d == {"ok": True, "collision": False, "min_clearance_m": rep.min_clearance_m, "closest": list(rep.closest)}
    assert default.is_valid(HOME) and default.states_valid([HOME])[0]


def test_known_collisions_per_group(default, table):
    face = _solutions(default.scene, (0.12, 0.0, 1.26), (0, -PI / 2, 0))  # gripper in front of the face
    assert face and all(default.check(q).collision for q in face)
    assert {_group(default, default.check(q).closest[1]) for q in face} == {"user"}
    top = _solutions(table.scene, (0.8, -0.3, 0.74), (PI, 0, 0))  # TCP on the table top
    assert top and all(table.check(q).closest[1] == "table_top" and table.check(q).collision for q in top)
    self_hit = default.check((0, 0, 0.192, 0, 0, 0))  # elbow folded past zero: wrist into link 1
    assert self_hit.collision and _group(default, self_hit.closest[1]) == "arm"
    # wheelchair: a seeded search for states whose deepest contact is a wheelchair body
    rng = np.random.default_rng(11)
    Q = rng.uniform(LO, HI, (3000, 6))
    bad = Q[~default.states_valid(Q)]
    hits = [default.check(q) for q in bad[:400]]
    wc = [h for h in hits if _group(default, h.closest[1]) == "wheelchair"]
    assert wc and all(h.collision for h in wc)


def test_known_free_clears_every_group_by_its_margin(default):
    """HOME, brute force over every body: distance >= margin for all of them (python-fcl pairs)."""
    from collision_models.geometry import signed_distance
    import fcl

    F = default._frames(np.asarray(HOME)[None])[0]
    for k, m in enumerate(default._mov):
        o = fcl.CollisionObject(m.geometry, fcl.Transform(F[m.frame][:3, :3] @ m.local[:3, :3], F[m.frame][:3, :3] @ m.local[:3, 3] + F[m.frame][:3, 3]))
        for i, b in enumerate(default.scene.bodies):
            if default._allowed(m, b.name):
                continue
            assert signed_distance(o, default.scene.fcl_objects[i]) >= b.margin_m - 1e-9, (m.name, b.name)


# -- exactness ---------------------------------------------------------------------------------------
def _surface(shape, size, T, n=30):
    s = [float(v) for v in size]
    if shape == "box":
        local = box_surface_local(np.asarray(s) / 2, n)
    else:
        r = s[0]
        half = 0.0 if shape == "sphere" else s[1] / 2
        u = np.linspace(0, 2 * PI, 2 * n, endpoint=False)
        if shape == "cylinder":
            z = np.linspace(-half, half, n)
            U, Z = np.meshgrid(u, z)
            side = np.stack([r * np.cos(U).ravel(), r * np.sin(U).ravel(), Z.ravel()], 1)
            rr = np.linspace(0, r, n // 2)
            U2, R2 = np.meshgrid(u, rr)
            cap = np.stack([(R2 * np.cos(U2)).ravel(), (R2 * np.sin(U2)).ravel(), np.zeros(U2.size)], 1)
            local = np.concatenate([side, cap + [0, 0, half], cap - [0, 0, half]])
        else:
            v = np.linspace(-PI / 2, PI / 2, n)
            U, V = np.meshgrid(u, v)
            sph = np.stack([np.cos(V) * np.cos(U), np.cos(V) * np.sin(U), np.sin(V)], -1).reshape(-1, 3) * r
            z = np.linspace(-half, half, n)
            U3, Z3 = np.meshgrid(u, z)
            side = np.stack([r * np.cos(U3).ravel(), r * np.sin(U3).ravel(), Z3.ravel()], 1)
            up = sph[sph[:, 2] >= 0] + [0, 0, half]
            dn = sph[sph[:, 2] <= 0] - [0, 0, half]
            local = np.concatenate([up, dn, side])
    return local @ T[:3, :3].T + T[:3, 3]


def _min_dist(P, Q):
    best = np.inf
    for i in range(0, len(P), 2000):
        d = np.sqrt(((P[i:i + 2000, None, :] - Q[None, :, :]) ** 2).sum(-1)).min()
        best = min(best, d)
    return best


def test_clearance_matches_brute_force_surface_distances(table):
    rng = np.random.default_rng(5)
    Q = rng.uniform(LO, HI, (600, 6))
    Q = Q[table.states_valid(Q)][:60]
    shapes_seen = set()
    for q in Q:
        rep = table.check(q)
        a, b = rep.closest
        if b not in table.scene.index or a == "link_base":
            continue
        body = table.scene.body(b)
        if body.shape in shapes_seen and len(shapes_seen) < 3:
            continue
        F = table._frames(q[None])[0]
        m = next(m for m in table._mov if m.name == a)
        L = float(np.linalg.norm(m.b - m.a))
        Pa = _surface("capsule", (m.radius, L), F[m.frame] @ m.local)
        Pb = _surface(body.shape, body.size, body.T)
        brute = _min_dist(Pa, Pb)
        assert rep.distance_m <= brute + 1e-6
        assert brute - rep.distance_m < 0.015, (a, b, body.shape)
        shapes_seen.add(body.shape)
    assert len(shapes_seen) >= 2


def test_numpy_bounds_bracket_python_fcl(table):
    rng = np.random.default_rng(9)
    Q = rng.uniform(LO, HI, (25, 6))
    F = table._frames(Q)
    lb, ub, _ = collision_reference.pair_bounds(F, *table._kargs, True, True, FCL_BAND_M)
    for n in range(len(Q)):
        for p in range(lb.shape[1]):
            v, _ = table._exact_pair(p, F[n])  # raw python-fcl (no cap)
            tol = 1e-5 + 2e-3 * (abs(v) + 0.15)  # python-fcl's GJK overestimates, relative to the distance
            assert lb[n, p] <= v + tol and v <= ub[n, p] + tol, table._pair_names(p)


# -- properties --------------------------------------------------------------------------------------
@HSET
@given(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6))
def test_free_state_has_clearance_at_least_its_margins(u):
    c = _CHECKER["default"]
    q = LO + np.asarray(u) * (HI - LO)
    valid = c.is_valid(q)
    rep = c.check(q)
    assert valid == (not rep.collision)
    if valid:
        assert rep.min_clearance_m >= 0.0
        assert rep.distance_m >= rep.min_clearance_m


_CHECKER = {"default": CollisionChecker("default")}


def _ball_scene(tmp_path_factory, z):
    p = tmp_path_factory.mktemp("ball") / f"ball_{z:.4f}.json"
    p.write_text(json.dumps({"frame": "base", "bodies": [
        {"name": "ball", "shape": "sphere", "size": [0.08], "pose": {"position": [0.3, 0.1, z], "rpy": [0, 0, 0]}, "margin_m": 0.02}]}))
    return CollisionChecker(Scene.load(str(p)))


@settings(derandomize=True, max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6), st.floats(0.0, 0.3), st.floats(0.01, 0.3))
def test_moving_a_body_away_never_reduces_clearance(tmp_path_factory, u, h, dh):
    q = LO + np.asarray(u) * (HI - LO)
    probe = _CHECKER["default"]
    A, B = probe._segments(probe._frames(q[None]))
    top = float(np.max(np.maximum(A[0, :, 2], B[0, :, 2]) + probe._mr))
    z1 = top + 0.08 + h
    c1 = _ball_scene(tmp_path_factory, z1).clearances(q[None])[0]
    c2 = _ball_scene(tmp_path_factory, z1 + dh).clearances(q[None])[0]
    assert c2 >= c1 - 1e-9


# -- motions -----------------------------------------------------------------------------------------
def _plate_checker(tmp_path, with_plate=True):
    bodies = []
    if with_plate:
        bodies.append({"name": "plate", "shape": "box", "size": [0.5, 0.002, 0.8],
                       "pose": {"position": [0.45, 0.0, 0.2], "rpy": [0, 0, 0]}, "margin_m": 0.0})
    p = tmp_path / f"plate_{with_plate}.json"
    p.write_text(json.dumps({"frame": "base", "bodies": bodies}))
    return CollisionChecker(Scene.load(str(p)))


def test_thin_obstacle_between_two_free_states_is_caught(tmp_path):
    c = _plate_checker(tmp_path)
    q0 = np.array([-0.6, 0.3, -1.2, 0.0, 0.9, 0.0])
    q1 = q0.copy()
    q1[0] = 0.6
    assert c.is_valid(q0) and c.is_valid(q1)
    assert not c.motion_valid(q0, q1)
    assert _plate_checker(tmp_path, with_plate=False).motion_valid(q0, q1)
    # the densest fallback is at most max_step_m of motion per check
    assert c.displacement_bound(q0, q1) > 0.5


def test_motion_valid_agrees_with_dense_sampling(default):
    rng = np.random.default_rng(2)
    starts = rng.uniform(LO, HI, (300, 6))
    starts = starts[default.states_valid(starts)][:25]
    for q0 in starts:
        q1 = np.clip(q0 + rng.normal(0, 0.3, 6), LO, HI)
        if not default.is_valid(q1):
            continue
        ok = default.motion_valid(q0, q1)
        dense = default.states_valid(q0 + np.linspace(0, 1, 400)[:, None] * (q1 - q0)).all()
        if ok:
            assert dense  # never claims free where a dense check finds a collision


# -- attached objects ------------------------------------------------------------------------------
def test_attached_object_collides_with_the_users_head():
    base = CollisionChecker("default")
    sc = base.scene
    mouth = sc.spec.landmark("mouth")
    qs = [q for q in _solutions(sc, mouth + [0.30, 0.0, 0.0], (0, -PI / 2, 0)) if base.is_valid(q)]
    assert qs, "a free state with the gripper 30 cm in front of the mouth"
    rod = AttachedObject("rod", "capsule", (0.012, 0.25), Pose.from_dict({"position": [0, 0, 0.14], "rpy": [0, 0, 0]}), 0.0)
    carrying = base.with_attached(rod)
    assert base.attached == ()  # with_attached leaves the original alone
    for q in qs:
        rep = carrying.check(q)
        assert rep.collision and rep.closest[0] == "rod" and rep.closest[1] in ("face", "head"), rep
        assert not carrying.motion_valid(HOME, q)
    base.attach("bottle")
    assert base.attached[0].name == "bottle"
    base.detach()
    assert base.attached == ()


def test_region_distances_are_lower_bounds_of_the_tool_distance(default):
    rng = np.random.default_rng(4)
    Q = rng.uniform(LO, HI, (50, 6))
    d = default.region_distances(Q)
    assert set(d) >= {"head", "face", "chest", "arms", "lap"}
    F = default._frames(Q)
    k = next(i for i, m in enumerate(default._mov) if m.name == "gripper")
    head = default.scene.index["head"]
    for n in range(len(Q)):
        assert d["head"][n] <= default._fcl_pair_distance(k, head, F[n]) + 1e-7


def test_region_distances_with_a_near_cutoff_change_no_near_verdict():
    """The compiled region distances from joints (FK inside the kernel) equal those from the
    checker's frames and the numpy reference's; with ``near_m`` every value below it is the same
    and every other stays at or above it, so no speed limit changes (carrying a box, too), on
    random states and along a dense stream (where values are carried from state to state)."""
    checker = CollisionChecker("default", attached=(AttachedObject.named("phone"),))
    ref = CollisionChecker("default", attached=(AttachedObject.named("phone"),), compiled=False)
    rng = np.random.default_rng(8)
    via = rng.uniform(LO, HI, (8, 6))
    dense = np.concatenate([a + np.linspace(0, 1, 300, endpoint=False)[:, None] * (b - a) for a, b in zip(via[:-1], via[1:])])
    for Q in (rng.uniform(LO, HI, (400, 6)), dense):  # random states; a stream, whose values are carried
        _region_cutoff_case(checker, ref, Q)
    # the speed-limit function and the verification pass the cutoff only to a function that takes it
    from planner.speed_limits import RegionSpeedLimits, near_cutoff

    assert near_cutoff(checker.region_distances, RegionSpeedLimits()) == {"near_m": 0.30}
    assert near_cutoff(lambda Q: {}, RegionSpeedLimits()) == {}


def _region_cutoff_case(checker, ref, Q):
    from planner.speed_limits import RegionSpeedLimits

    plain = checker.region_distances(Q)
    from_frames = checker.region_distances(Q, frames=checker.frames(Q))
    numpy_ref = ref.region_distances(Q)
    limits = RegionSpeedLimits()
    for near in (0.05, limits.near_m):
        cut = checker.region_distances(Q, near_m=near)
        cut_frames = checker.region_distances(Q, frames=checker.frames(Q), near_m=near)
        for region, d in plain.items():
            assert np.array_equal(cut[region], cut_frames[region])
            assert np.array_equal(d, from_frames[region])
            assert np.abs(d - numpy_ref[region]).max() < 1e-12
            below = d < near
            assert np.array_equal(cut[region][below], d[below]) and (cut[region][~below] >= near).all()
        if near == limits.near_m:
            assert np.array_equal(limits.speed_limit(cut), limits.speed_limit(plain))
    assert any((checker.region_distances(Q, near_m=0.05)[r] != plain[r]).any() for r in plain)  # far bodies were spared


def test_attached_box_clearance_is_exact_not_its_bounding_capsule(tmp_path):
    """Regression: an attached box is enclosed by a capsule; that capsule's distance to a world box
    was once used as an upper bound, reporting a 0.42 m hanger 0.10 m closer than it is."""
    import fcl

    from collision_models.geometry import fcl_geometry, fcl_transform
    from planner.collision import AttachedObject, CollisionChecker
    from planner.kinematics import Kinematics
    from core.poses import Pose

    wall = {"name": "wall", "shape": "box", "size": [1.2, 0.02, 2.0],
            "pose": {"position": [0.25, -0.55, 0.3], "quaternion_wxyz": [1, 0, 0, 0]}, "margin_m": 0.015}
    path = tmp_path / "wall.json"
    path.write_text(json.dumps({"frame": "base", "bodies": [wall]}))
    hanger = AttachedObject("hanger_box", "box", (0.012, 0.42, 0.20), Pose((0.0, 0.0, 0.15), (1.0, 0.0, 0.0, 0.0)), 0.005)
    checker = CollisionChecker(str(path), attached=(hanger,))
    kin = Kinematics()
    wall_obj = fcl.CollisionObject(fcl.Box(1.2, 0.02, 2.0), fcl_transform(Pose.from_dict(wall["pose"]).matrix()))
    rng = np.random.default_rng(4)
    compared = 0
    for q in rng.uniform([-1.0, -0.5, -2.0, -1.0, 0.0, -1.0], [0.0, 0.8, -0.5, 1.0, 2.0, 1.0], size=(300, 6)):
        rep = checker.check(q)
        assert checker.is_valid(q) == (not rep.collision)
        T = kin.tcp(q) @ hanger.pose.matrix()
        box = fcl.CollisionObject(fcl_geometry("box", hanger.size), fcl_transform(T))
        d = fcl.distance(box, wall_obj, fcl.DistanceRequest(enable_signed_distance=True), fcl.DistanceResult())
        ref = d - 0.015 - 0.005
        assert rep.min_clearance_m <= ref + 1e-6
        if set(rep.closest) == {"hanger_box", "wall"} and d > 0:
            assert rep.min_clearance_m == pytest.approx(ref, abs=1e-6)
            compared += 1
    assert compared > 10


def test_min_clearance_over_states_equals_brute_force_minimum():
    from planner.robot_model import RobotModel

    checker = CollisionChecker("table")
    lim = RobotModel.default().limits
    Q = np.random.default_rng(21).uniform(lim.lower, lim.upper, size=(150, 6))
    per_state = checker.clearances(Q)
    value, n, pair = checker.min_clearance(Q)
    assert value == pytest.approx(float(per_state.min()), abs=1e-12)
    assert per_state[n] == pytest.approx(value, abs=1e-12)
    assert checker.check(Q[n]).closest == pair


def test_variants_share_the_scene_tables_and_build_the_same_checker(monkeypatch):
    """A variant (an attached object, an allowed contact) reuses the scene's arm, world tables and
    static clearance; built from nothing it has the same tables, bit for bit."""
    from planner import collision
    from planner.collision import AttachedObject, CollisionChecker
    from planner.scene import Scene

    scene = Scene.load("kitchen")
    variants = lambda: [CollisionChecker(scene), CollisionChecker(scene, attached=(AttachedObject.named("hanger"),)),
                        CollisionChecker(scene, attached=(AttachedObject.named("bottle"),), allow=(("gripper", "oven_handle"),))]
    shared = variants()
    assert all(c._w is shared[0]._w for c in shared)
    monkeypatch.setattr(collision, "_SHARED", {})  # nothing shared: every checker builds its own
    monkeypatch.setattr(collision, "_shared", lambda sc: collision._scene_tables(sc))
    for a, b in zip(shared, variants()):
        assert b._w is not a._w
        assert len(a._kargs) == len(b._kargs) and all(np.array_equal(x, y) for x, y in zip(a._kargs, b._kargs))
        assert (a._static_clear, a._static_pair, a._static_dist) == (b._static_clear, b._static_pair, b._static_dist)
        assert np.array_equal(a._pair_rho, b._pair_rho) and [m.name for m in a._mov] == [m.name for m in b._mov]
    # the ACM and the checker's own allowed contacts decide the pairs as a per-pair lookup would
    for c in shared:
        pairs = {(c._mov[k].name, c.scene.bodies[i].name) for k, i in zip(c._ek, c._em)}
        assert not any(c._allowed(c._mov[k], c.scene.bodies[i].name) for k, i in zip(c._ek, c._em))
        assert (("gripper", "oven_handle") in pairs) == (not c.allow)
