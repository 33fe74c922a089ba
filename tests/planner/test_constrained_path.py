"""The door held by its handle (issue 16): the grasp's turn about the handle varies along the swing
where the nominal grasp is blocked (planner/constrained_path.py), the handle goes with the door,
and the door's variant is the one whose whole task can be followed.

Oracles: pinocchio FK of the exported URDF (``fk``), the hinge, handle and targets read from the
scene YAML here, python-fcl on shapes built here; the product's own checker only where the test is
about which pairs it checks."""

import copy
import math
from dataclasses import replace

import fcl
import numpy as np
import pinocchio as pin
import pytest
import yaml

from core.arm import HOME
from core.errors import Infeasible
from planner.adl_catalog import DOOR_RESISTANCE_KG, GRASP_FREEDOM_DEG, get_task
from planner.collision import CollisionChecker
from planner.constrained_path import check_on_handle
from planner.goals import resolve_pose
from planner.ik import InverseKinematics
from planner.path_planning import PlannerSettings, plan_cartesian
from planner.pipeline import PlanningPipeline
from planner.robot_model import RobotModel
from planner.scene import Scene
from planner.task_compiler import _compile, _task_follows, choose_variant, compile_task, grasp_turns
from tests.planner.test_assistance_adls import KITCHEN, MOUNT, fk, oven_plan, planner  # noqa: F401 - fixtures

OVEN_HANDLE = next(b for b in KITCHEN["bodies"] if b["name"] == "oven_handle")
OVEN_HINGE = next(b for b in KITCHEN["bodies"] if b["name"] == "oven_door")["articulation"]


def _scene(tmp_path, name: str, edit) -> tuple[Scene, dict]:
    doc = copy.deepcopy(KITCHEN)
    edit(doc)
    f = tmp_path / f"{name}.yaml"
    f.write_text(yaml.safe_dump(doc))
    return Scene.load(f), doc


def _oven_ahead(doc):
    """The oven 16 cm further ahead and 8 cm lower, alone: no grasp turn held through the swing can
    be followed (checked below)."""
    doc["bodies"] = [b for b in doc["bodies"] if not b["name"].startswith("fridge")]
    doc["targets"] = [t for t in doc["targets"] if t["name"] == "oven_handle"]
    for b in doc["bodies"]:
        if b["name"].startswith("oven"):
            b["pose"]["position"][0] += 0.16
            b["pose"]["position"][2] -= 0.08
            if "articulation" in b:
                b["articulation"]["point"][0] += 0.16
                b["articulation"]["point"][2] -= 0.08
    doc["targets"][0]["position"][0] += 0.16
    doc["targets"][0]["position"][2] -= 0.08


@pytest.fixture(scope="module")
def ahead(tmp_path_factory):
    scene, doc = _scene(tmp_path_factory.mktemp("ahead"), "oven_ahead", _oven_ahead)
    rob = RobotModel.default()
    start = InverseKinematics(rob).kin.tcp(np.array(HOME))
    goals = compile_task(get_task("door_open"), scene, start)
    pipe = PlanningPipeline(rob, CollisionChecker(scene, rob))
    res = pipe.run({"t": "ahead"}, np.array(HOME), goals, PlannerSettings(seed=1), scene.name)
    assert res.ok, res.error
    return scene, doc, pipe, goals, res


def _grip_frames(fk, Q, doc):
    """Per setpoint (wheelchair frame, pinocchio FK): the TCP pose, and the point of the handle's axis
    the hand holds (the handle's centre line, through the TCP's y axis)."""
    T = fk(Q)
    T[:, :3, 3] += MOUNT  # the mount is a pure translation (rpy 0 in wheelchair.yaml)
    handle = np.asarray(next(b for b in doc["bodies"] if b["name"] == "oven_handle")["pose"]["position"], float)
    target = next(t for t in doc["targets"] if t["name"] == "oven_handle")
    R0 = pin.rpy.rpyToMatrix(*target["rpy"])
    grip_tcp = R0.T @ (handle - np.asarray(target["position"], float))
    grip_tcp[1] = 0.0  # on the TCP y axis' line through the handle's centre
    return T, np.einsum("sij,j->si", T[:, :3, :3], grip_tcp) + T[:, :3, 3], R0


def _turn_about_handle(T, R0, hinge_axis, angle):
    """The rotation of each TCP about the handle (its y axis) from the grasp carried round the hinge
    by ``angle``: the nominal orientation there is Rot(axis, angle) R0."""
    out = []
    for Ti, a in zip(T, angle):
        Rn = pin.exp3(hinge_axis * a) @ R0
        R = Rn.T @ Ti[:3, :3]
        out.append((math.atan2(R[0, 2] - R[2, 0], R[0, 0] + R[2, 2]), math.acos(min(1.0, R[1, 1]))))
    return np.array(out)


def test_where_the_nominal_grasp_is_blocked_the_turn_varies_along_the_swing(ahead, fk):
    """Held at any grasp turn (0, +-15, +-30, +-45 deg) the swing is blocked (at the target's own the
    rigid IK chain fails on the opening arc), so the follower turns the hand about the handle as the
    door drops: the plan verifies, and on every 4 ms setpoint (pinocchio FK) the
    handle point the hand holds is within 1 cm of its circle about the hinge, the turn is within
    +-GRASP_FREEDOM_DEG and actually changes along the swing, and the handle's direction stays put;
    the simulated arm's independent monitor finds nothing wrong with the stream."""
    scene, doc, pipe, goals, res = ahead
    ik = InverseKinematics(pipe.robot)
    opening_goal = next(g for g in goals if g.label.startswith("open the oven"))
    grasp = next(s for s in res.segments if s.goal.label == "grasp the oven handle")
    task = get_task("door_open")
    start = pipe.kin.tcp(np.array(HOME))
    for turn in grasp_turns(GRASP_FREEDOM_DEG):
        held = _compile(task, task.variants[0].steps, scene, start, None, turn, grasp_freedom_deg=0.0)
        assert not _task_follows(held, scene, pipe.robot, ik), math.degrees(turn)
    with pytest.raises(Infeasible) as e:
        plan_cartesian(pipe.segment_checker(opening_goal), ik, grasp.stream.q[-1], opening_goal.poses, "rigid")
    assert e.value.code in ("collision", "cartesian_discontinuity", "unreachable")
    axis = np.asarray(OVEN_HINGE["axis"], float)
    hinge = np.asarray(next(b for b in doc["bodies"] if b["name"] == "oven_door")["articulation"]["point"], float)
    grip0 = _grip_frames(fk, grasp.stream.q[-1:], doc)[1][0]
    r0 = grip0 - hinge
    turns = []
    for label in ("open the oven door 70 deg", "close the oven door"):
        seg = next(s for s in res.segments if s.goal.label == label)
        assert seg.path.planner == "ik_ladder" and seg.report.ok
        assert res.to_dict()["segments"][res.segments.index(seg)]["grasp_freedom_rad"] == pytest.approx(math.radians(GRASP_FREEDOM_DEG))
        T, grip, R0 = _grip_frames(fk, seg.stream.q, doc)
        rel = grip - hinge
        radial = rel - np.outer(rel @ axis, axis)
        off = np.hypot(np.linalg.norm(radial, axis=1) - np.linalg.norm(r0 - (r0 @ axis) * axis), rel @ axis - r0 @ axis)
        assert off.max() <= 0.01, (label, off.max())
        r0p = r0 - (r0 @ axis) * axis
        angle = np.arctan2(np.cross(r0p, radial) @ axis, radial @ r0p)
        tt = _turn_about_handle(T, R0, axis, angle)
        assert np.degrees(np.abs(tt[:, 0])).max() <= GRASP_FREEDOM_DEG + 1e-6, label
        assert np.degrees(tt[:, 1]).max() <= 2.0, label  # the handle stays between the fingers
        turns.append(np.degrees(tt[:, 0]))
    opening, closing = turns
    assert np.ptp(opening) >= 5.0  # not one rigid turn: it changes on the way
    assert abs(opening[0]) <= 0.5 and abs(closing[-1]) <= 0.5  # grasped and let go at the target's own turn
    # the whole stream, by the simulated arm's independent monitor (limits, torques with the door's
    # resistance on every setpoint, clearance of the arm to the user and the wheelchair, near-user speed)
    from clients.invariants import InvariantMonitor

    mon = InvariantMonitor(scene_doc=scene.export("base"), payload_kg=DOOR_RESISTANCE_KG, check_groups=("user", "wheelchair"))
    assert mon.check_stream(res.stream.q, res.stream.qd, res.stream.qdd) == []


def test_the_verifier_refuses_a_stream_that_leaves_the_handle(ahead):
    """The setpoint check of the grasp: the swing above fails with grasp_constraint, naming the turn,
    against a freedom narrower than the turn it uses, and against a handle path 2 cm away."""
    scene, doc, pipe, goals, res = ahead
    seg = next(s for s in res.segments if s.goal.label.startswith("open the oven"))
    tol = seg.goal.grasp_tolerance
    assert check_on_handle(seg.report, seg.stream, pipe.kin, seg.goal.poses, tol).ok
    narrow = check_on_handle(seg.report, seg.stream, pipe.kin, seg.goal.poses, replace(tol, turn_rad=math.radians(3.0)))
    assert not narrow.ok and narrow.reason == "grasp_constraint" and narrow.facts["turn_deg"] > 3.0
    moved = []
    for T in seg.goal.poses:
        T = T.copy()
        T[:3, 3] += (0.0, 0.0, 0.02)
        moved.append(T)
    off = check_on_handle(seg.report, seg.stream, pipe.kin, moved, tol)
    assert not off.ok and off.reason == "grasp_constraint" and off.facts["off_path_mm"] >= 15.0


def test_the_handle_swings_with_the_door_and_only_the_hand_may_touch_it(oven_plan, fk, planner):
    """While the door swings the handle is carried with it (placed by pinocchio FK, its centre on its
    circle about the hinge, at the swing's angle), not left in the world at the closed door's place
    (no moving body is checked against the world's handle then); the gripper holds it, and an arm
    link put where the carried handle is collides (python-fcl says the shapes overlap)."""
    pipe = planner.pipeline("kitchen")
    axis = np.asarray(OVEN_HINGE["axis"], float)
    hinge = np.asarray(OVEN_HINGE["point"], float)
    c0 = np.asarray(OVEN_HANDLE["pose"]["position"], float)
    for seg in oven_plan.segments:
        if not seg.goal.label.startswith(("open the oven", "close the oven")):
            continue
        handle = next(o for o in seg.goal.also_attached if o.name == "carried_oven_handle")
        assert handle.shape == OVEN_HANDLE["shape"] and tuple(handle.size) == tuple(OVEN_HANDLE["size"])
        H = handle.pose.matrix()
        T = fk(seg.stream.q)
        centre = np.einsum("sij,j->si", T[:, :3, :3], H[:3, 3]) + T[:, :3, 3] + MOUNT
        rel, rel0 = centre - hinge, c0 - hinge
        off = np.linalg.norm(rel, axis=1) - np.linalg.norm(rel0)
        assert np.abs(off).max() <= 0.01 and np.abs((rel - rel0) @ axis).max() <= 0.01
        angle = np.degrees(np.arctan2(np.cross(rel0, rel) @ axis, rel @ rel0))
        assert np.ptp(angle) >= 69.0  # carried through the whole swing
        checker = pipe.segment_checker(seg.goal)
        scene = checker.scene
        links = {s.link for s in scene.arm_shapes}
        assert all(frozenset((m, "oven_handle")) in checker._allow for m in links)
        # an arm link (link3's capsule) put on the carried handle: checked, so in collision
        q = seg.stream.q[len(seg.stream.q) // 2]
        link3 = next(s for s in scene.arm_shapes if s.link == "link3")
        F = checker.frames(q[None])[0][int(link3.parent[len("link"):])]  # the frame the capsule rides on
        mid3 = F[:3, :3] @ ((np.asarray(link3.a) + np.asarray(link3.b)) / 2) + F[:3, 3]
        Tt = pipe.kin.tcp(q)
        probe = replace(handle, pose=type(handle.pose).from_matrix(np.linalg.inv(Tt) @ _at(mid3)))
        over = CollisionChecker(scene, pipe.robot, attached=(seg.goal.attached, probe), allow=seg.goal.allow)
        rep = over.check(q)
        assert rep.collision and "carried_oven_handle" in rep.closest, rep
        cyl = fcl.CollisionObject(fcl.Cylinder(*handle.size), fcl.Transform(_at(mid3)[:3, :3], mid3))
        cap = fcl.CollisionObject(fcl.Capsule(link3.radius, float(np.linalg.norm(np.subtract(link3.b, link3.a)))),
                                  fcl.Transform(F[:3, :3] @ _z_to(np.subtract(link3.b, link3.a)), mid3))
        assert fcl.distance(cyl, cap, fcl.DistanceRequest(), fcl.DistanceResult()) <= 0.0
        assert checker.check(q).min_clearance_m >= 0.0  # as planned: the gripper holds it


def _at(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _z_to(v) -> np.ndarray:
    """A rotation taking z to the direction of ``v``."""
    v = np.asarray(v, float) / np.linalg.norm(v)
    return pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), v).matrix()


def _oven_blocked(doc):
    """A crate where the oven door passes about 47 deg into its drop (and outside the refrigerator
    door's swing): the pre-grasp and the grasp stay clear, but the oven door cannot swing."""
    doc["bodies"].append({"name": "crate", "shape": "box", "size": [0.08, 0.08, 0.08],
                          "pose": {"position": [0.33, -0.74, 0.80], "rpy": [0, 0, 0]}, "margin_m": 0.01})


def test_the_door_variant_is_chosen_by_whether_the_whole_task_can_be_followed(tmp_path, planner):
    """In the kitchen the oven (the paper's door) is chosen. With the oven's swing blocked (a crate
    under the handle's path) its first goal still has clear configurations, which the first-goal
    rule would have taken; the choice falls back to the refrigerator, whose plan verifies."""
    rob = RobotModel.default()
    task = get_task("door_open")
    start = planner.kin.tcp(np.array(HOME))
    kitchen = planner.pipeline("kitchen").checker.scene
    assert choose_variant(task, kitchen, start, rob).name == "oven"
    scene, _ = _scene(tmp_path, "oven_blocked", _oven_blocked)
    oven_goals = compile_task(task, scene, start)  # compiled in the variant chosen
    first = next(g for g in compile_task(task, kitchen, start) if g.kind == "free")
    resolve_pose(InverseKinematics(rob), CollisionChecker(scene, rob), first.tcp_pose, np.zeros(6), first.label)
    assert choose_variant(task, scene, start, rob).name == "fridge"
    assert any(g.label.startswith("open the refrigerator") for g in oven_goals)
    res = PlanningPipeline(rob, CollisionChecker(scene, rob)).run({"t": "blocked"}, np.array(HOME), oven_goals,
                                                                   PlannerSettings(seed=1), scene.name)
    assert res.ok, res.error


def test_a_block_that_fails_from_the_candidate_ompl_reached_is_retried_from_the_best_one(planner, monkeypatch):
    """The door held rigidly (no grasp freedom) from HOME: its pre-grasp pose has two collision-free
    IK candidates, and the rigid swing follows only from the best one. OMPL (the real one) is aimed at
    the second when it is given the whole goal region, as it may reach any of them: the block then
    fails on the swing and is retried from each other candidate alone, the best one included, and
    the plan says which one the free move ended in."""
    from dataclasses import replace as _replace

    import planner.stages as stages_module  # the path stage calls plan_free

    real = stages_module.plan_free
    aimed = []

    def reaches_the_second(checker, q0, goals, lo, hi, settings):
        aimed.append(len(goals))
        if len(goals) > 1:
            return _replace(real(checker, q0, goals[1:2], lo, hi, settings), goal_index=1)
        return real(checker, q0, goals, lo, hi, settings)

    monkeypatch.setattr(stages_module, "plan_free", reaches_the_second)
    pipe = planner.pipeline("kitchen")
    task = get_task("door_open")
    goals = _compile(task, task.variants[0].steps, pipe.checker.scene, planner.kin.tcp(np.array(HOME)), None, 0.0,
                     grasp_freedom_deg=0.0)
    res = pipe.run({"t": "retry"}, np.array(HOME), goals, PlannerSettings(seed=1), "kitchen")
    assert res.ok, res.error
    assert aimed[0] >= 2 and aimed[1:] == [1]  # the whole region first, then one candidate alone
    first = res.to_dict()["segments"][0]
    assert first["goal_candidate"] == 0 and first["n_goal_candidates"] == aimed[0]


def test_compiled_nearest_pieces_equal_the_numpy_brute_force():
    """The grasp check's nearest handle-path piece (compiled) against every piece in numpy: the same
    piece (the first on a tie), fraction and distance, on random polylines with repeated vertices."""
    from planner.kernels.path import nearest_pieces

    rng = np.random.default_rng(11)
    for _ in range(50):
        M, S = int(rng.integers(1, 60)), int(rng.integers(1, 300))
        V = np.cumsum(rng.normal(scale=0.02, size=(M + 1, 3)), axis=0)
        V[rng.integers(0, M + 1)] = V[rng.integers(0, M + 1)]  # a zero-length piece now and then
        X = V[rng.integers(0, M + 1, S)] + rng.normal(scale=0.01, size=(S, 3))
        A, d = V[:-1], np.diff(V, axis=0)
        L2 = np.maximum((d * d).sum(axis=1), 1e-18)
        x = X[:, None, :] - A[None]
        s = np.clip((x * d[None]).sum(axis=2) / L2, 0.0, 1.0)
        dist = np.linalg.norm(x - s[..., None] * d[None], axis=2)
        m = dist.argmin(axis=1)
        idx, frac, pos = nearest_pieces(X, np.ascontiguousarray(A), np.ascontiguousarray(d), L2)
        np.testing.assert_allclose(pos, dist.min(axis=1), rtol=0, atol=1e-15)
        same = idx == m
        # a different piece only where two pieces are equally near (to rounding)
        np.testing.assert_allclose(dist[np.arange(S), idx][~same], dist[np.arange(S), m][~same], atol=1e-15)
        np.testing.assert_allclose(frac[same], s[np.arange(S), m][same], atol=1e-12)
