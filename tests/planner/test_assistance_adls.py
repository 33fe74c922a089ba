"""Assistance ADLs that do not give up (issue 16): the phone in speaker mode when the ear is out of
the user's margins, hold_heavy's real limits (joint torque, then the rating), and the caveat of the
ADLs we plan only kinematically. Oracles: pinocchio FK of the exported URDF, python-fcl distances,
the independent Newton-Euler of tests/independent.py, the scene and body YAML read directly."""

import math
import time
from pathlib import Path

import fcl
import numpy as np
import pinocchio as pin
import pytest
import yaml

from core.arm import HOME
from planner.adl_catalog import AdlTask, Step, Variant, get_task
from planner.task_compiler import choose_variant, compile_task
from planner.api import Planner
from planner.collision import CollisionChecker
from planner.feasibility import run_feasibility
from planner.robot_model import RobotModel
from planner.urdf_export import export_urdf
from tests.independent import rnea
from tests.planner.test_dynamics import reference_bodies

BODIES = Path(__file__).resolve().parents[2] / "collision_models" / "bodies"
PHONE = yaml.safe_load((BODIES / "objects.yaml").read_text())["objects"]["phone"]
HEAD_MARGIN_M = yaml.safe_load((BODIES / "anthropometry.yaml").read_text())["margins"]["head"]
HEAD_SPEED_MPS = 0.15  # docs/SAFETY.md: within 0.30 m of the head and face
NEAR_HEAD_M = 0.30


@pytest.fixture(scope="module")
def planner():
    return Planner()


@pytest.fixture(scope="module")
def fk(tmp_path_factory):
    """TCP poses (base frame) of joint vectors by pinocchio on the exported URDF (not the product's FK)."""
    p = tmp_path_factory.mktemp("urdf") / "xarm6.urdf"
    p.write_text(export_urdf())
    m = pin.buildModelFromUrdf(str(p))
    d = m.createData()
    tcp = m.getFrameId("tcp")

    def tcp_poses(Q):
        out = []
        for q in np.atleast_2d(Q):
            pin.framesForwardKinematics(m, d, np.asarray(q, float))
            out.append(d.oMf[tcp].homogeneous.copy())
        return np.array(out)

    return tcp_poses


def _phone_in_tcp() -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = PHONE["pose"]["position"]
    assert PHONE["pose"]["rpy"] == [0.0, 0.0, 0.0]  # the phone box is aligned with the TCP axes
    return T


@pytest.fixture(scope="module")
def phone_plan(planner):
    res = planner.plan({"adl": "phone_ear", "seed": 1})
    assert res.ok, res.error
    return res


def test_phone_is_planned_in_speaker_mode_for_the_default_user(phone_plan):
    assert phone_plan.to_dict()["variant"] == "speaker"
    tr = phone_plan.trajectory()
    assert tr["variant"] == "speaker" and tr["summary"]["variant"] == "speaker"
    assert all(s.report.ok for s in phone_plan.segments)


def test_the_ear_pose_is_inside_the_default_users_head_margin(planner):
    """Why the ear is not used: the phone at the ear target is closer to the head than the head's
    margin (python-fcl distance from a box built here to the scene's head capsule)."""
    scene = planner.pipeline("phone").checker.scene
    ear = next(t for t in scene.spec.targets if t.name == "phone_at_ear")
    T = scene.to_base(ear.pose.matrix()) @ _phone_in_tcp()
    box = fcl.CollisionObject(fcl.Box(*PHONE["size"]), fcl.Transform(T[:3, :3], T[:3, 3]))
    head = scene.fcl_objects[scene.index["head"]]
    d = fcl.distance(box, head, fcl.DistanceRequest(), fcl.DistanceResult())
    assert d < HEAD_MARGIN_M


def test_speaker_hold_pose_is_25_to_35_cm_in_front_of_the_face(planner, phone_plan, fk):
    scene = planner.pipeline("phone").checker.scene
    face = scene.body("face")
    assert face.shape == "sphere"
    centre, radius = face.T[:3, 3], float(face.size[0])
    T = fk(phone_plan.stream.q[-1])[0]
    C = (T @ _phone_in_tcp())[:3, 3]
    d = np.linalg.norm(C - centre) - radius
    assert 0.25 <= d <= 0.35, d
    fwd = scene.to_base(np.eye(4))[:3, 0]  # the wheelchair's x (forward) in the base frame
    to_phone = (C - centre) / np.linalg.norm(C - centre)
    assert math.degrees(math.acos(to_phone @ fwd)) <= 30.0  # in front of the face, not beside it
    # screen (the TCP y face) toward the face, microphone end (along the tool axis) toward the mouth
    screen, mic_axis = T[:3, 1], T[:3, 2]
    M = np.eye(4)
    M[:3, 3] = scene.spec.landmark("mouth")
    mouth = scene.to_base(M)[:3, 3]
    assert math.degrees(math.acos(screen @ (centre - C) / np.linalg.norm(centre - C))) <= 50.0
    assert math.degrees(math.acos(mic_axis @ (mouth - C) / np.linalg.norm(mouth - C))) <= 45.0


def test_speaker_approach_keeps_the_heads_speed_limit(planner, phone_plan, fk):
    """Where the phone's centre is within 0.30 m of the face surface, the TCP and the phone's centre
    move at most 0.15 m/s (finite differences of the pinocchio FK of the 4 ms setpoints)."""
    scene = planner.pipeline("phone").checker.scene
    face = scene.body("face")
    s = phone_plan.stream
    T = fk(s.q)
    P_tcp = T[:, :3, 3]
    P_phone = (T @ _phone_in_tcp())[:, :3, 3]
    near = np.linalg.norm(P_phone - face.T[:3, 3], axis=1) - float(face.size[0]) < NEAR_HEAD_M
    assert near[-1] and near.sum() > 10  # the hold pose is in the head's zone, and so is the end of the approach
    for P in (P_tcp, P_phone):
        v = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff(s.t)
        assert v[near[1:] & near[:-1]].max() <= HEAD_SPEED_MPS * 1.02


def test_speaker_mode_plans_for_the_small_and_the_large_user(planner):
    """The speaker target follows the user's mouth (p05 female, p95 male scene variants)."""
    out = run_feasibility({"goals": [{"adl": "phone_ear", "user_size": ["p05", "p95"]}]}, planner=planner)
    assert [(r["user_size"], r["feasible"], r.get("variant")) for r in out["results"]] == [("p05", True, "speaker"),
                                                                                             ("p95", True, "speaker")]


def test_a_variant_clear_of_the_margins_is_the_one_used(planner):
    """choose_variant takes the first variant whose goal is clear (here the speaker pose, listed first),
    and falls back on the last one otherwise."""
    phone = get_task("phone_ear")
    scene = planner.pipeline("phone").checker.scene
    start = planner.kin.tcp(np.array(HOME))
    speaker, ear = (next(v for v in phone.variants if v.name == n) for n in ("speaker", "ear"))
    first_clear = AdlTask("t", 9, "t", "phone", speaker.steps, "not achieved", held_from_start=("phone", 0.2),
                          variants=(speaker, ear))
    assert choose_variant(first_clear, scene, start).name == "speaker"
    assert choose_variant(phone, scene, start).name == "speaker"  # the ear is not clear: the fallback
    goals = compile_task(phone, scene, start)
    assert [g.label for g in goals] == [s.label for s in speaker.steps]
    no_variants = AdlTask("t", 9, "t", "phone", (Step("free", "phone_speaker"),), "not achieved")
    assert choose_variant(no_variants, scene, start) is None
    assert isinstance(speaker, Variant)


# -- hold_heavy -------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def heavy_2kg(planner):
    return planner.plan({"adl": "hold_heavy", "seed": 1, "payload_kg": 2.0})


def test_hold_heavy_plans_and_verifies_with_2_kg(planner, heavy_2kg):
    res = heavy_2kg
    assert res.ok, res.error
    assert res.goal_error_m <= 1e-3
    scene = planner.pipeline("holding").checker.scene
    for seg in res.segments:
        assert seg.goal.payload_kg == 2.0 and seg.report.ok
        checker = CollisionChecker(scene, attached=(seg.goal.attached,) if seg.goal.attached else (), allow=seg.goal.allow)
        assert checker.states_valid(seg.stream.q).all(), seg.goal.label
    # the torques the plan reports are the independent Newton-Euler's, within the joints' limits
    rob = RobotModel.default()
    bodies = reference_bodies(rob, 2.0)
    s = res.stream
    tau = np.array([rnea(q, qd, qdd, bodies) for q, qd, qdd in zip(s.q[::10], s.qd[::10], s.qdd[::10])])
    assert (np.abs(tau).max(axis=0) <= np.asarray(rob.limits.torque)).all()


def test_hold_heavy_over_the_rating_is_refused_for_payload_limit(planner):
    for kg in (None, 4.2):  # the task's own 10 lb (4.54 kg), and 4.2 kg: each over 5 kg with the 0.82 kg gripper
        req = {"adl": "hold_heavy", "seed": 1} | ({"payload_kg": kg} if kg else {})
        res = planner.plan(req)
        assert not res.ok and res.reason == "payload_limit", res.error
        d = res.error["detail"]
        assert d["payload_kg"] + d["tool_kg"] > d["rated_kg"]


def test_hold_heavy_within_the_rating_but_over_joint3s_torque_is_refused(planner, heavy_2kg):
    """4.17 kg + 0.82 kg fits the 5 kg rating, but statically needs more than joint3's 32 N m: the
    independent Newton-Euler says so along the motion the 2 kg plan took, and the planner refuses it
    for torque_limit at joint 3."""
    rob = RobotModel.default()
    assert 4.17 + rob.tool.mass <= rob.rated_payload_kg
    z = np.zeros(6)
    bodies = reference_bodies(rob, 4.17)
    static = np.array([rnea(q, z, z, bodies) for q in heavy_2kg.stream.q[::10]])
    assert np.abs(static[:, 2]).max() > rob.limits.torque[2]
    res = planner.plan({"adl": "hold_heavy", "seed": 1, "payload_kg": 4.17})
    assert not res.ok and res.reason == "torque_limit", res.error
    assert res.error["detail"]["joint"] == 3 and res.error["detail"]["needed_nm"] > res.error["detail"]["limit_nm"]


# -- caveats ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("adl", ["hold_medicine", "jar_lid"])
def test_kinematics_only_adls_plan_with_a_caveat(planner, adl):
    res = planner.plan({"adl": adl, "seed": 1})
    assert res.ok, res.error
    caveat = res.to_dict()["caveat"]
    assert caveat == get_task(adl).caveat and "two-finger gripper" in caveat and caveat.startswith("kinematics only")
    assert res.trajectory()["caveat"] == caveat
    assert "variant" not in res.to_dict()


def test_feasibility_reports_the_caveat_and_the_variant(planner):
    out = run_feasibility({"goals": [{"adl": "jar_lid"}, {"adl": "phone_ear"}, {"adl": "ground_pick"}]}, planner=planner)
    jar, phone, ground = out["results"]
    assert jar["feasible"] and jar["caveat"] == get_task("jar_lid").caveat
    assert phone["feasible"] and phone["variant"] == "speaker" and "caveat" not in phone
    assert ground["feasible"] and "caveat" not in ground and "variant" not in ground


# -- paper comparison: the task part's extents -------------------------------------------------------

@pytest.fixture(scope="module")
def comparison(planner):
    from reports.paper_comparison import compare

    return compare(planner)


def test_task_part_extents_leave_out_the_transit_from_home(planner, comparison, fk):
    """The task part's extents are the X/Y/Z ranges of the pinocchio TCP over every segment but the
    first (the free move from HOME), recomputed here from the plan."""
    by_id = {r.id: r for r in comparison}
    for adl in ("table_pick", "door_open"):
        res = planner.plan({"adl": adl, "seed": 1})
        assert res.segments[0].goal.kind == "free"
        P = fk(np.concatenate([s.stream.q for s in res.segments[1:]]))[:, :3, 3]
        np.testing.assert_allclose(by_id[adl].task_extents_cm, (P.max(axis=0) - P.min(axis=0)) * 100, atol=1e-6)
        assert [label for label, _ in by_id[adl].task_segments] == [s.goal.label for s in res.segments[1:]]


def test_every_task_part_difference_over_5_cm_is_explained(comparison):
    from reports.paper_comparison import DIFFERENCE_CM, extent_differences

    assert all(r.ok for r in comparison)
    for r in comparison:
        diffs = {d.axis: d for d in extent_differences(r)}
        for k, axis in enumerate("XYZ"):
            big = abs(r.task_extents_cm[k] - r.paper_cm[k]) > DIFFERENCE_CM
            assert (axis in diffs) == big, (r.id, axis)
            if big:
                assert diffs[axis].explanation, (r.id, axis, diffs[axis].direction)
                assert all(cm >= 1.0 for _, cm in diffs[axis].set_by)


def test_paper_comparison_markdown_names_each_difference(comparison, tmp_path):
    from reports.paper_comparison import extent_differences, write_markdown

    out = tmp_path / "cmp.md"
    write_markdown(comparison, out)
    text = out.read_text()
    for d in (d for r in comparison for d in extent_differences(r)):
        assert f"**{d.adl} {d.axis}: ours {d.ours_cm:.1f}, paper {d.paper_cm:.2f} cm**" in text
    assert "not explained yet" not in text


# -- through the service ------------------------------------------------------------------------------

@pytest.mark.e2e
def test_service_reply_and_stored_trajectory_name_the_variant_and_the_caveat(tmp_path):
    """The real service (its worker process, zenoh on loopback): the plan reply and the stored
    trajectory file both carry the variant (phone) and the caveat (jar)."""
    from harness.procs import free_port, ready_client, spawn, terminate

    port = free_port()
    svc = spawn(["serve", "--listen", f"tcp/127.0.0.1:{port}", "--workers", "1"], tmp_path / "serve.log")
    try:
        c = ready_client(port, arm=False, timeout=60)
        try:
            phone = c.plan({"adl": "phone_ear", "seed": 1}, timeout=60)
            assert phone["ok"] and phone["variant"] == "speaker" and "caveat" not in phone
            assert c.fetch(phone["plan_id"], timeout=30)["variant"] == "speaker"
            jar = c.plan({"adl": "jar_lid", "seed": 1}, timeout=60)
            assert jar["caveat"] == get_task("jar_lid").caveat and "variant" not in jar
            assert c.fetch(jar["plan_id"], timeout=30)["caveat"] == jar["caveat"]
        finally:
            c.close()
    finally:
        terminate(svc)


# -- door_open: the hinged door of the paper ------------------------------------------------------

SCENES = Path(__file__).resolve().parents[2] / "collision_models" / "scenes"
KITCHEN = yaml.safe_load((SCENES / "kitchen.yaml").read_text())
MOUNT = np.array(yaml.safe_load((BODIES / "wheelchair.yaml").read_text())["mount_base_position"], float)


def _kitchen(name: str, key: str = "bodies") -> dict:
    return next(b for b in KITCHEN[key] if b["name"] == name)


def _on_the_door_arc(P_w: np.ndarray, door: str, handle_target: str) -> tuple[np.ndarray, np.ndarray, float]:
    """Per TCP position (wheelchair frame): its distance from the circle the handle's grasp point
    describes about the hinge (the YAML's articulation and target, read here), and the signed
    swing angle (rad) about the hinge axis from the closed handle; and that circle's radius."""
    art = _kitchen(door)["articulation"]
    axis = np.asarray(art["axis"], float) / np.linalg.norm(art["axis"])
    hinge = np.asarray(art["point"], float)
    g = np.asarray(_kitchen(handle_target, "targets")["position"], float) - hinge
    h0 = g @ axis
    r0_vec = g - h0 * axis
    r0 = float(np.linalg.norm(r0_vec))
    rel = P_w - hinge
    h = rel @ axis
    radial = rel - h[:, None] * axis
    r = np.linalg.norm(radial, axis=1)
    off = np.hypot(r - r0, h - h0)  # distance from the circle
    angle = np.arctan2(np.cross(r0_vec, radial) @ axis, radial @ r0_vec)
    return off, angle, r0


@pytest.fixture(scope="module")
def oven_plan(planner):
    res = planner.plan({"adl": "door_open", "seed": 1})
    assert res.ok, res.error
    return res


def _fridge_task():
    door = get_task("door_open")
    fridge = next(v for v in door.variants if v.name == "fridge")
    return AdlTask("door_open", 6, door.title, "kitchen", fridge.steps, door.paper_verdict, variants=(fridge,))


@pytest.fixture(scope="module")
def fridge_plan(planner):
    from planner.path_planning import PlannerSettings

    pipe = planner.pipeline("kitchen")
    goals = compile_task(_fridge_task(), pipe.checker.scene, planner.kin.tcp(np.array(HOME)))
    res = pipe.run({"adl": "door_open", "variant": "fridge"}, np.array(HOME), goals, PlannerSettings(seed=1), "kitchen")
    assert res.ok, res.error
    return res


def _swing(res, what: str):
    opening = next(s for s in res.segments if s.goal.label.startswith(f"open the {what} door"))
    closing = next(s for s in res.segments if s.goal.label == f"close the {what} door")
    return opening, closing


@pytest.mark.parametrize("what, door, handle, degrees", [("oven", "oven_door", "oven_handle", 70.0),
                                                         ("refrigerator", "fridge_door", "fridge_handle", 60.0)])
def test_the_hand_follows_the_doors_arc_through_the_configured_swing(request, fk, what, door, handle, degrees):
    """Every 4 ms setpoint of the opening and of the closing puts the TCP (pinocchio FK of the
    exported URDF, moved to the wheelchair frame by the mount in wheelchair.yaml) within 1 cm of the
    circle the handle describes about the hinge of the scene file; the opening sweeps the configured
    angle (the oven's drop at least 70 deg, the fridge's swing at least 60 deg), the closing back."""
    res = request.getfixturevalue("oven_plan" if what == "oven" else "fridge_plan")
    assert degrees >= (70.0 if what == "oven" else 60.0)
    opening, closing = _swing(res, what)
    for seg, start_deg, end_deg in ((opening, 0.0, degrees), (closing, degrees, 0.0)):
        P = fk(seg.stream.q)[:, :3, 3] + MOUNT  # the mount is a pure translation (rpy 0 in wheelchair.yaml)
        off, angle, r0 = _on_the_door_arc(P, door, handle)
        assert r0 > 0.4  # a door's handle, not a point near the hinge
        assert off.max() <= 0.01, (seg.goal.label, off.max())
        sweep = np.degrees(angle)
        assert abs(sweep[0] - start_deg) <= 0.5 and abs(sweep[-1] - end_deg) <= 0.5, (seg.goal.label, sweep[[0, -1]])
        assert sweep.min() >= -1.0 and sweep.max() <= degrees + 1.0  # never beyond the closed door or the swing


def test_the_oven_is_the_default_door_and_the_door_travels_with_the_hand(oven_plan, fk):
    """The paper's extents (Z 87.63 cm) point to the oven: the variant planned by default. The
    segments that hold the handle carry the door (attached) with its resistance as payload, and the
    carried door, placed by the pinocchio TCP, stays clear of the user and the wheelchair (python-fcl
    distances to boxes and capsules built from the exported scene)."""
    from planner.adl_catalog import DOOR_RESISTANCE_KG

    assert oven_plan.to_dict()["variant"] == "oven" and oven_plan.trajectory()["variant"] == "oven"
    tr = oven_plan.trajectory()
    held = [s for s in tr["segments"] if s["label"].startswith(("open the oven", "close the oven"))]
    assert len(held) == 2 and all(s["attached"] == "carried_oven_door" and s["payload_kg"] == DOOR_RESISTANCE_KG for s in held)
    assert all(s.report.ok for s in oven_plan.segments)
    opening, closing = _swing(oven_plan, "oven")
    obj = opening.goal.attached
    assert obj.shape == "box" and tuple(obj.size) == tuple(_kitchen("oven_door")["size"])
    T_obj = obj.pose.matrix()
    door_box = fcl.Box(*obj.size)
    scene_doc = Planner().pipeline("kitchen").checker.scene.export("base")
    people = [b for b in scene_doc["bodies"] if b.get("group") in ("user", "wheelchair")]
    geoms = []
    for b in people:
        s = b["size"]
        g = {"box": lambda: fcl.Box(*s), "sphere": lambda: fcl.Sphere(s[0]), "capsule": lambda: fcl.Capsule(s[0], s[1]),
             "cylinder": lambda: fcl.Cylinder(s[0], s[1])}[b["shape"]]()
        M = np.eye(4)
        M[:3, :3] = pin.Quaternion(*b["pose"]["quaternion_wxyz"]).matrix() if "quaternion_wxyz" in b["pose"] else \
            pin.rpy.rpyToMatrix(*b["pose"]["rpy"])
        M[:3, 3] = b["pose"]["position"]
        geoms.append(fcl.CollisionObject(g, fcl.Transform(M[:3, :3], M[:3, 3])))
    worst = np.inf
    for seg in (opening, closing):
        for T in fk(seg.stream.q[::5]):
            D = T @ T_obj
            o = fcl.CollisionObject(door_box, fcl.Transform(D[:3, :3], D[:3, 3]))
            worst = min(worst, min(fcl.distance(o, g, fcl.DistanceRequest(), fcl.DistanceResult()) for g in geoms))
    assert worst > 0.05, worst


MOVED_BODY_MPS = 0.25  # docs/SAFETY.md: a door, drawer or lid the arm moves, at its handle


@pytest.mark.parametrize("what", ["oven", "refrigerator", "drawer"])
def test_a_door_or_drawer_the_arm_moves_goes_no_faster_than_near_the_user(request, planner, fk, what):
    """The hand (pinocchio TCP of the exported URDF, finite differences of the 4 ms setpoints) and the
    corners of the handle it holds stay within the body speed while the door swings or the drawer slides,
    although neither is near the user (the arm may go 1 m/s elsewhere)."""
    if what == "drawer":
        res = planner.plan({"adl": "drawer_open", "seed": 1})
        assert res.ok, res.error
        moving = [s for s in res.segments if s.goal.label.startswith("pull the drawer")]
    else:
        moving = list(_swing(request.getfixturevalue("oven_plan" if what == "oven" else "fridge_plan"), what))
    assert moving
    for seg in moving:
        corners = [np.zeros(3)]
        if seg.goal.attached is not None and seg.goal.attached.shape == "box":
            half = np.asarray(seg.goal.attached.size) / 2
            T_obj = seg.goal.attached.pose.matrix()
            for sign in np.ndindex(2, 2, 2):  # the carried door's corners, in the TCP frame
                corners.append(T_obj[:3, :3] @ (half * (2 * np.array(sign) - 1)) + T_obj[:3, 3])
        T = fk(seg.stream.q)
        for c in corners:
            P = T[:, :3, :3] @ c + T[:, :3, 3]
            v = np.linalg.norm(np.diff(P, axis=0), axis=1) / 0.004
            assert v.max() <= MOVED_BODY_MPS * 1.001, (seg.goal.label, v.max())
        assert np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).max() / 0.004 > 0.5 * MOVED_BODY_MPS  # it does move


def test_grasp_turns_are_tried_nearest_first_within_the_freedom():
    from planner.adl_catalog import GRASP_FREEDOM_DEG
    from planner.task_compiler import grasp_turns

    turns = np.degrees(grasp_turns(GRASP_FREEDOM_DEG))
    np.testing.assert_allclose(turns, [0, 15, -15, 30, -30, 45, -45])
    assert grasp_turns(0.0) == (0.0,)
    door = get_task("door_open")
    assert {v.name for v in door.variants} == {"oven", "fridge"} and all(v.grasp_freedom_deg == GRASP_FREEDOM_DEG for v in door.variants)


def test_the_drawer_is_its_own_entry(planner):
    res = planner.plan({"adl": "drawer_open", "seed": 1})
    assert res.ok, res.error
    assert res.scene == "drawer" and get_task("drawer_open").table1_no == 6
    assert "variant" not in res.to_dict()


# -- feed: the bite presentation --------------------------------------------------------------------

OBJECTS = yaml.safe_load((BODIES / "objects.yaml").read_text())["objects"]
MARGINS = yaml.safe_load((BODIES / "anthropometry.yaml").read_text())["margins"]
PRESENT_MPS = 0.06  # the issue: at most 0.06 m/s over the last 10 cm


def _capsule_in_tcp(name: str) -> tuple[fcl.Capsule, np.ndarray, np.ndarray]:
    """A spoon part from objects.yaml as python-fcl builds it, its pose in the TCP frame, and the
    point of it farthest out along its axis (for the bowl: the spoon tip)."""
    o = OBJECTS[name]
    assert o["shape"] == "capsule" and o["pose"]["rpy"] == [0.0, 0.0, 0.0]  # along the TCP z
    r, length = o["size"]
    T = np.eye(4)
    T[:3, 3] = o["pose"]["position"]
    tip = T[:3, 3] + np.array([0.0, 0.0, length / 2 + r])
    return fcl.Capsule(r, length), T, tip


def _user_body(scene, name: str) -> fcl.CollisionObject:
    b = next(b for b in scene.export("base")["bodies"] if b["name"] == name)
    s = b["size"]
    g = fcl.Sphere(s[0]) if b["shape"] == "sphere" else fcl.Capsule(s[0], s[1])
    M = pin.Quaternion(*b["pose"]["quaternion_wxyz"]).matrix() if "quaternion_wxyz" in b["pose"] else pin.rpy.rpyToMatrix(*b["pose"]["rpy"])
    return fcl.CollisionObject(g, fcl.Transform(M, np.asarray(b["pose"]["position"], float)))


def _distances(fk, Q, part: str, body) -> np.ndarray:
    geom, T_part, _ = _capsule_in_tcp(part)
    out = []
    for T in fk(Q):
        P = T @ T_part
        o = fcl.CollisionObject(geom, fcl.Transform(P[:3, :3], P[:3, 3]))
        out.append(fcl.distance(o, body, fcl.DistanceRequest(), fcl.DistanceResult()))
    return np.array(out)


@pytest.fixture(scope="module")
def feed_plans(planner):
    out = {}
    for standoff, hold in ((None, None), (0.025, 1.0)):
        req = {"adl": "feed", "seed": 1}
        if standoff is not None:
            req["presentation"] = {"standoff_m": standoff, "hold_s": hold}
        res = planner.plan(req)
        assert res.ok, res.error
        out[standoff or 0.04] = (res, hold or 3.0)
    return out


@pytest.mark.parametrize("standoff", [0.04, 0.025])
def test_the_spoon_tip_stops_at_the_stand_off_from_the_face(planner, feed_plans, fk, standoff):
    """Over the whole plan the spoon's bowl (objects.yaml, python-fcl) comes no closer to the face
    sphere than the stand-off, and reaches it within 2 mm; the spoon tip is then in front of the
    mouth, the face's closest surface point straight behind it."""
    res, _ = feed_plans[standoff]
    scene = planner.pipeline("feeding").checker.scene
    face = _user_body(scene, "face")
    d = _distances(fk, res.stream.q[::2], "spoon_bowl", face)
    assert abs(d.min() - standoff) <= 0.002, (d.min(), standoff)
    _, T_bowl, tip = _capsule_in_tcp("spoon_bowl")
    seg = next(s for s in res.segments if s.goal.label == "present the bite")
    T = fk(seg.stream.q[-1])[0]
    P_tip = (T @ np.r_[tip, 1.0])[:3]
    c, r = scene.body("face").T[:3, 3], float(scene.body("face").size[0])
    assert abs(np.linalg.norm(P_tip - c) - r - standoff) <= 0.002  # the tip itself at the stand-off
    M = np.eye(4)
    M[:3, 3] = scene.spec.landmark("mouth")
    mouth = scene.to_base(M)[:3, 3]
    assert np.linalg.norm(P_tip - mouth) <= standoff + 0.01  # in front of the lips, not beside them


@pytest.mark.parametrize("standoff", [0.04, 0.025])
def test_near_the_face_the_spoon_moves_slowly_along_the_normal_and_rests(planner, feed_plans, fk, standoff):
    """Wherever the spoon tip is within 10 cm of the face surface, the tip and the TCP move at most
    0.06 m/s (finite differences of the pinocchio FK of the 4 ms setpoints); in and out they move
    along one straight line, the face's forward normal (the chair's +x); and the spoon rests at the
    stand-off for the hold time."""
    res, hold = feed_plans[standoff]
    scene = planner.pipeline("feeding").checker.scene
    c, r = scene.body("face").T[:3, 3], float(scene.body("face").size[0])
    _, _, tip = _capsule_in_tcp("spoon_bowl")
    s = res.stream
    T = fk(s.q)
    P_tip = np.einsum("nij,j->ni", T, np.r_[tip, 1.0])[:, :3]
    near = np.linalg.norm(P_tip - c, axis=1) - r < 0.10
    assert near.sum() > 100
    for P in (P_tip, T[:, :3, 3]):
        v = np.linalg.norm(np.diff(P, axis=0), axis=1) / np.diff(s.t)
        assert v[near[1:] | near[:-1]].max() <= PRESENT_MPS * 1.001
    fwd = scene.to_base(np.eye(4))[:3, 0]
    line = P_tip[near] - P_tip[near][0]
    off_line = line - np.outer(line @ fwd, fwd)
    assert np.abs(off_line).max() <= 0.001  # straight in and straight out along the normal
    seg = next(x for x in res.segments if x.goal.label == "present the bite")
    q = seg.stream.q
    still = np.all(np.abs(q - q[-1]) < 1e-12, axis=1)
    n_still = int(np.argmin(still[::-1])) if not still.all() else len(still)  # the trailing run at rest
    assert n_still * seg.stream.dt >= hold - 1e-9
    assert seg.goal.hold_s == hold and seg.goal.max_speed_mps == PRESENT_MPS


def test_no_other_body_enters_the_face_or_head_margin(planner, feed_plans, fk):
    """Only the spoon's front may come inside the face and head margins, and only in the
    presentation: the handle keeps both margins on every setpoint (python-fcl), the bowl keeps them
    outside the presentation, and the arm and gripper keep every user margin by the simulated arm's
    independent MuJoCo monitor (no code shared with the planner)."""
    from clients.invariants import InvariantMonitor

    res, _ = feed_plans[0.025]  # the least stand-off brings everything closest
    scene = planner.pipeline("feeding").checker.scene
    face, head = _user_body(scene, "face"), _user_body(scene, "head")
    for seg in res.segments:
        Q = seg.stream.q[::2]
        assert _distances(fk, Q, "spoon_handle", face).min() >= MARGINS["face"] - 1e-4, seg.goal.label
        assert _distances(fk, Q, "spoon_handle", head).min() >= MARGINS["head"] - 1e-4, seg.goal.label
        presenting = seg.goal.label in ("present the bite", "retreat from the mouth")
        bowl_face = _distances(fk, Q, "spoon_bowl", face).min()
        assert (bowl_face < MARGINS["face"]) == presenting, (seg.goal.label, bowl_face)
        if not presenting:
            assert _distances(fk, Q, "spoon_bowl", head).min() >= MARGINS["head"] - 1e-4, seg.goal.label
            assert not seg.goal.margin_exceptions
    mon = InvariantMonitor(scene_doc=scene.export("base"), payload_kg=0.05, check_groups=("user", "wheelchair"))
    s = res.stream
    assert mon.check_stream(s.q, s.qd, s.qdd) == []


@pytest.mark.parametrize("presentation, code", [({"standoff_m": 0.015}, "standoff_out_of_range"),
                                                ({"standoff_m": 0.081}, "standoff_out_of_range"),
                                                ({"hold_s": -1.0}, "hold_out_of_range"),
                                                ({"hold_s": 31.0}, "hold_out_of_range")])
def test_bad_presentation_values_are_structured_errors(planner, presentation, code):
    from core.errors import InvalidInput

    with pytest.raises(InvalidInput) as e:
        planner.plan({"adl": "feed", "seed": 1, "presentation": presentation})
    d = e.value.to_dict()["error"]
    key = next(iter(presentation))
    assert d["code"] == code and d["detail"]["field"] == f"presentation.{key}"
    assert d["detail"]["value"] == presentation[key] and len(d["detail"]["allowed"]) == 2
    assert "outside" in d["message"] and "give a value" in d["message"]


def test_a_presentation_for_another_adl_is_refused(planner):
    from core.errors import InvalidInput

    with pytest.raises(InvalidInput) as e:
        planner.plan({"adl": "table_pick", "seed": 1, "presentation": {"standoff_m": 0.04}})
    assert e.value.code == "presentation_unused" and e.value.detail["field"] == "presentation"


@pytest.mark.parametrize("value", [float("nan"), float("inf"), "40 mm"])
def test_non_finite_or_non_numeric_stand_off_is_refused_by_the_schema(planner, value):
    from planner.adl_catalog import Presentation
    from core.errors import InvalidInput

    with pytest.raises(InvalidInput) as e:
        planner.plan({"adl": "feed", "seed": 1, "presentation": {"standoff_m": value}})
    err = e.value.to_dict()["error"]
    assert err["code"] == "invalid_request" and err["detail"]["errors"][0]["field"].startswith("presentation.standoff_m")
    if isinstance(value, float):  # the planner's own range check refuses it too (no NaN slips through)
        with pytest.raises(InvalidInput) as e2:
            Presentation.of({"standoff_m": value})
        assert e2.value.code == "standoff_out_of_range"


# -- Table 1 through feasibility, the demo's report and the UI's words -----------------------------

def test_feasibility_shows_the_hinged_door_the_presentation_and_speaker_mode(planner):
    """`adl-motion feasibility`'s verdicts and table: door_open (the oven), feed (the presentation)
    and phone_ear (speaker) feasible, each with its variant; the table names it after the ADL."""
    from rich.console import Console

    from clients.commands_analysis import _render_feasibility

    doc = run_feasibility({"goals": [{"adl": "door_open"}, {"adl": "feed"}, {"adl": "phone_ear"}, {"adl": "jar_lid"}]},
                          planner=planner)
    got = {r["id"]: (r["feasible"], r.get("variant")) for r in doc["results"]}
    assert got == {"door_open": (True, "oven"), "feed": (True, "presentation"), "phone_ear": (True, "speaker"),
                   "jar_lid": (True, None)}
    con = Console(record=True, width=80)
    _render_feasibility(doc, con)
    text = con.export_text()
    for row in ("door_open (oven)", "feed (presentation)", "phone_ear (speaker)", "jar_lid *"):
        assert row in text, text
    assert "caveat" in text


def test_the_demo_report_and_the_ui_name_the_variant_and_the_caveat(tmp_path):
    from clients.demo import AdlOutcome, write_report
    from clients.ui.words import plan_note

    door = AdlOutcome("door_open", 6, "t", "achieved", True, "ok", peak_torque_nm=[1.0] * 6, variant="oven")
    jar = AdlOutcome("jar_lid", 11, "t", "not achieved", True, "ok", peak_torque_nm=[1.0] * 6, caveat=get_task("jar_lid").caveat)
    text = write_report(tmp_path, [door, jar], {}).read_text()
    assert "| feasible (oven) |" in text and "| feasible * |" in text
    assert get_task("jar_lid").caveat in text
    assert "oven door" in plan_note({"variant": "oven"}) and "speaker" in plan_note({"variant": "speaker"})
    assert "lean in" in plan_note({"variant": "presentation"})
    note = plan_note({"caveat": get_task("jar_lid").caveat})
    assert note.startswith("Only the arm's movement is planned") and "fixture" in note
    assert plan_note({}) == ""


# -- end to end: the simulated arm executes them, its independent monitor clean ----------------------

from tests.e2e.test_adls_on_sim_arm import _execute, rig  # noqa: E402,F401  (the real service and sim arm)


@pytest.mark.e2e
@pytest.mark.flaky(reruns=0)  # retries only on a measured stall, in _execute
@pytest.mark.parametrize("adl", ["feed", "phone_ear"])
def test_the_presentation_and_speaker_mode_execute_on_the_simulated_arm(rig, adl):
    """Planned by the real service from the arm's joints, streamed at 250 Hz to the MuJoCo arm,
    whose independent monitor (limits, MuJoCo torques, clearance of the arm to the user, near-user
    speed) counts no violation (``_execute``); the arm ends where the plan ends."""
    from planner.kinematics import Kinematics

    c, _, _ = rig
    plan, _, ev, tries = _execute(c, rig[1], {"adl": adl, "seed": 1})
    assert plan["variant"] == ("presentation" if adl == "feed" else "speaker")
    traj = c.fetch(plan["plan_id"], timeout=30)
    time.sleep(0.2)
    kin = Kinematics()
    q_arm = np.asarray([float(v) for v in c.status()["arm"]["q"]])
    err_mm = float(np.linalg.norm(kin.tcp(q_arm)[:3, 3] - kin.tcp(np.asarray(traj["q"][-1]))[:3, 3]) * 1000)
    assert err_mm <= 2.0, (adl, err_mm, tries)
    _execute(c, rig[1], {"joints": list(HOME), "seed": 1, "scene": "default"})
