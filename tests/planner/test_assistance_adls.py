"""Assistance ADLs that do not give up (issue 16): the phone in speaker mode when the ear is out of
the user's margins, hold_heavy's real limits (joint torque, then the rating), and the caveat of the
ADLs we plan only kinematically. Oracles: pinocchio FK of the exported URDF, python-fcl distances,
the independent Newton-Euler of tests/independent.py, the scene and body YAML read directly."""

import math
from pathlib import Path

import fcl
import numpy as np
import pinocchio as pin
import pytest
import yaml

from core.arm import HOME
from planner.adl_catalog import AdlTask, Step, Variant, choose_variant, compile_task, get_task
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
    from planner.paper_comparison import compare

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
    from planner.paper_comparison import DIFFERENCE_CM, extent_differences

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
    from planner.paper_comparison import extent_differences, write_markdown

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
