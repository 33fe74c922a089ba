"""The planning pipeline end to end on pose and joint goals (ADL tasks: test_adl_tasks.py)."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from core.arm import HOME
from planner.api import Planner
from planner.collision import CollisionChecker
from planner.kinematics import Kinematics
from planner.path_planning import PlannerSettings
from planner.pipeline import PlanningPipeline, SegmentGoal
from planner.robot_model import RobotModel

GOAL_JOINTS = [0.9, 0.2, -1.4, 0.4, 1.1, -0.3]


@pytest.fixture(scope="module")
def planner():
    return Planner()


@pytest.fixture(scope="module")
def joint_plan(planner):
    res = planner.plan({"joints": GOAL_JOINTS, "seed": 3})
    assert res.ok, res.error
    return res


def test_trajectory_file_is_consistent_by_finite_differences(joint_plan):
    tr = joint_plan.trajectory()
    t, q, qd, qdd = (np.array(tr[k]) for k in ("t", "q", "qd", "qdd"))
    dt = tr["dt"]
    assert dt == 0.004 and np.allclose(np.diff(t), dt)
    # central differences of q agree with the file's qd, and of qd with qdd (to O(dt^2 * jerk))
    np.testing.assert_allclose((q[2:] - q[:-2]) / (2 * dt), qd[1:-1], atol=2e-3)
    np.testing.assert_allclose((qd[2:] - qd[:-2]) / (2 * dt), qdd[1:-1], atol=0.12)
    assert np.allclose(qd[0], 0) and np.allclose(qd[-1], 0)
    np.testing.assert_allclose(q[-1], GOAL_JOINTS, atol=1e-6)
    assert len(tr["tau"]) == len(q) and tr["joint_names"] == [f"joint{i}" for i in range(1, 7)]


def test_limits_hold_on_every_setpoint_independently(joint_plan):
    """Recompute velocity/acceleration/jerk from q alone and check them against the limits."""
    lim = RobotModel.default().limits
    q = joint_plan.stream.q
    dt = joint_plan.stream.dt
    v = np.diff(q, axis=0) / dt
    a = np.diff(v, axis=0) / dt
    j = np.diff(a, axis=0) / dt
    assert np.all(np.abs(v) <= np.array(lim.velocity) * 1.001)
    assert np.all(np.abs(a) <= np.array(lim.acceleration) * 1.01)
    assert np.all(np.abs(j) <= np.array(lim.jerk) * 1.05)


def test_every_setpoint_is_collision_free_for_a_fresh_checker(joint_plan):
    checker = CollisionChecker("default")
    assert checker.states_valid(joint_plan.stream.q).all()


@pytest.fixture(scope="module")
def blocked_scene(tmp_path_factory, planner):
    """The default scene plus a box across the direct joint-space move from HOME to GOAL_JOINTS."""
    base = planner.pipeline().checker.scene.export("base")
    kin = Kinematics()
    mid = kin.tcp(0.5 * (np.array(HOME) + np.array(GOAL_JOINTS)))[:3, 3]
    block = {"name": "blocker", "shape": "box", "size": [0.12, 0.12, 0.12],
             "pose": {"position": mid.tolist(), "quaternion_wxyz": [1, 0, 0, 0]}, "margin_m": 0.01}
    path = tmp_path_factory.mktemp("scenes") / "blocked.json"
    path.write_text(json.dumps(dict(base, bodies=base["bodies"] + [block])))
    return str(path)


def test_fixed_seed_reproduces_the_trajectory(blocked_scene):
    """OMPL runs (the direct move is blocked); two fresh planners, one seed: the same setpoints."""
    req = {"joints": GOAL_JOINTS, "scene": blocked_scene, "seed": 11, "time_budget_s": 3.0}
    a, b = Planner().plan(req), Planner().plan(dict(req))
    assert a.ok and b.ok and a.plan_id == b.plan_id, (a.error, b.error)
    assert a.segments[0].path.kind == "free"
    np.testing.assert_array_equal(a.stream.q, b.stream.q)
    c = Planner().plan(dict(req, seed=12))
    assert c.ok and c.plan_id != a.plan_id


def test_pose_goal_reached_within_tolerance(planner):
    res = planner.plan({"pose": {"position": [0.35, -0.1, 0.2], "rpy": [math.pi, 0, 0]}, "seed": 2})  # base frame
    assert res.ok, res.error
    assert res.goal_error_m <= 1e-3 and res.goal_error_rad <= math.radians(0.5)
    T = Kinematics().tcp(res.stream.q[-1])
    np.testing.assert_allclose(T[:3, 3], [0.35, -0.1, 0.2], atol=1e-3)


def test_tightened_torque_limit_is_reported_not_returned(planner):
    lim = RobotModel.default().limits
    weak = RobotModel.default().with_limits(replace(lim, torque=(50.0, 3.0, 32.0, 32.0, 32.0, 20.0)))
    pipe = PlanningPipeline(weak, CollisionChecker("default", weak))
    res = pipe.run({"joints": GOAL_JOINTS}, np.array(HOME), [SegmentGoal("free", "weak", joints=np.array(GOAL_JOINTS))],
                   PlannerSettings(seed=1), "default")
    assert not res.ok and res.reason == "torque_limit"


def test_obstacle_on_the_straight_path_forces_a_detour_or_no_path(planner, blocked_scene):
    """A box across the direct joint-space move: the plan goes around it or fails, never through."""
    checker = CollisionChecker(blocked_scene)
    assert not checker.motion_valid(np.array(HOME), np.array(GOAL_JOINTS))  # the straight move is blocked
    res = planner.plan({"joints": GOAL_JOINTS, "scene": blocked_scene, "seed": 5, "time_budget_s": 3.0})
    if res.ok:
        assert res.segments[0].path.kind == "free"
        assert checker.states_valid(res.stream.q).all()
    else:
        assert res.reason == "no_path"


def test_goal_inside_an_obstacle_is_refused_with_the_bodies(planner):
    # TCP goal inside the user's torso
    torso = next(b for b in planner.pipeline().checker.scene.export("base")["bodies"] if b["name"] == "torso")
    res = planner.plan({"pose": {"position": torso["pose"]["position"], "rpy": [math.pi, 0, 0]}, "seed": 1})
    assert not res.ok and res.reason in ("collision", "unreachable")
    assert res.error["message"]


def test_level_carry_holds_tolerance_on_every_setpoint():
    robot = RobotModel.default()
    kin = Kinematics(robot)
    pipe = PlanningPipeline(robot, CollisionChecker("default", robot))
    q0 = np.array([0.3, 0.1, -1.3, 0.0, 1.2, 0.0])
    T0 = kin.tcp(q0)
    T1 = T0.copy()
    T1[:3, 3] += [0.05, 0.15, 0.10]
    tol = math.radians(5)
    res = pipe.run({}, q0, [SegmentGoal("free", "carry", tcp_pose=T1, payload_kg=0.3, level_tolerance_rad=tol)],
                   PlannerSettings(seed=1), "default")
    assert res.ok, res.error
    z0 = T0[:3, 2]
    tilts = [math.acos(min(1.0, float(kin.tcp(q)[:3, 2] @ z0))) for q in res.stream.q]
    assert max(tilts) <= tol


def test_payload_over_rating_is_refused(planner):
    res = planner.plan({"joints": GOAL_JOINTS, "payload_kg": 6.0})
    assert not res.ok and res.reason == "payload_limit" and "5" in res.error["message"]


@pytest.mark.parametrize("bad, field", [
    ({"joints": [0, 0, 0]}, "joints"),
    ({"joints": GOAL_JOINTS, "adl": "table_pick"}, "goal"),
    ({"joints": GOAL_JOINTS, "bogus": 1}, "bogus"),
    ({"pose": {"position": [0.3, 0, 0.2], "quaternion_wxyz": [2, 0, 0, 0]}}, "quaternion"),
    ({"joints": [0, 3.0, 0, 0, 0, 0]}, "joint2"),
    ({"joints": GOAL_JOINTS, "planner": "Nope"}, "planner"),
])
def test_bad_requests_raise_structured_errors(planner, bad, field):
    from core.errors import InvalidInput

    with pytest.raises(InvalidInput) as e:
        planner.plan(bad)
    assert field in json.dumps(e.value.to_dict())


# -- scenes without a modelled user (issue 15) -------------------------------------------------------
@pytest.fixture(scope="module")
def no_regions_scene(tmp_path_factory, planner):
    """The default scene with the user's groups and regions stripped: no body is a user region."""
    base = planner.pipeline().checker.scene.export("base")
    bodies = [{k: v for k, v in b.items() if k not in ("group", "region")} for b in base["bodies"]]
    path = tmp_path_factory.mktemp("scenes") / "no_regions.json"
    path.write_text(json.dumps(dict(base, bodies=bodies)))
    return str(path)


def test_scene_without_user_regions_plans_joint_and_pose_goals_with_a_warning(no_regions_scene):
    from planner.pipeline import NO_USER_REGIONS

    p = Planner()
    assert not p.pipeline(no_regions_scene).checker.scene.regions
    joint = p.plan({"joints": GOAL_JOINTS, "scene": no_regions_scene, "seed": 3})
    pose = p.plan({"pose": {"position": [0.35, -0.1, 0.2], "rpy": [math.pi, 0, 0]}, "scene": no_regions_scene, "seed": 2})
    for res in (joint, pose):
        assert res.ok, res.error
        assert res.warnings == (NO_USER_REGIONS,)
        assert res.to_dict()["warnings"] == ["no user regions: near-user speed limits off"]
        # the bodies are still obstacles, and the TCP still keeps the arm's 1 m/s cap
        assert CollisionChecker(no_regions_scene).states_valid(res.stream.q).all()
        P = np.array([Kinematics().tcp(q)[:3, 3] for q in res.stream.q])
        assert (np.linalg.norm(np.diff(P, axis=0), axis=1) / res.stream.dt).max() <= 1.0 + 1e-6
    np.testing.assert_allclose(pose.stream.q[-1], pose.segments[0].path.waypoints[-1], atol=1e-6)


def test_scene_with_user_regions_has_no_warning(joint_plan):
    assert joint_plan.warnings == () and joint_plan.to_dict()["warnings"] == []


# -- compiled stages give the reference's setpoints -------------------------------------------------
@pytest.mark.parametrize("request_doc", [
    {"joints": GOAL_JOINTS, "seed": 3},
    {"pose": {"position": [0.35, -0.1, 0.2], "rpy": [math.pi, 0, 0]}, "seed": 2},
    {"adl": "shelf_pick", "seed": 1},
])
def test_compiled_pipeline_gives_the_reference_setpoints(request_doc):
    """Compiled dynamics and TOPP-RA against toppra's own solver with pinocchio callbacks, on fixed
    seeds: the same number of setpoints and the same joints to 1e-8 rad."""
    from planner.parameterization import ParameterizationOptions

    got = Planner().plan(dict(request_doc))
    ref_planner = Planner()
    scene = ref_planner.plan(dict(request_doc)).scene  # builds the pipeline of the request's scene
    ref_planner.pipeline(scene).options = ParameterizationOptions(compiled=False)
    ref = ref_planner.plan(dict(request_doc))
    assert got.ok and ref.ok, (got.error, ref.error)
    assert len(got.stream) == len(ref.stream)
    np.testing.assert_allclose(got.stream.q, ref.stream.q, atol=1e-8, rtol=0)
    np.testing.assert_allclose(got.tau, ref.tau, atol=1e-6, rtol=0)


# -- carried-object speed near the user (issue 14) ---------------------------------------------------
def _object_corner_speeds(seg):
    """Per 4 ms step, the fastest corner of the carried box, by the independent FK (tests/independent.py)."""
    from tests.independent import fk_frames

    o = seg.goal.attached
    T = o.pose.matrix()
    h = np.array(o.size) / 2
    corners = np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    P_tcp = corners @ T[:3, :3].T + T[:3, 3]
    tool = RobotModel.default().tool.tcp_xyz
    P = []
    for q in seg.stream.q:
        F = fk_frames(q)[5]
        R, p = F[:3, :3], F[:3, 3] + F[:3, :3] @ np.array(tool)
        P.append(P_tcp @ R.T + p)
    return np.linalg.norm(np.diff(np.array(P), axis=0), axis=2).max(axis=1) / seg.stream.dt


def _carry_ratio(planner, res):
    """Peak of (fastest corner speed / the near-user limit at that step) over the carried segments."""
    pipe = planner.pipeline(res.scene)
    worst, near_steps = 0.0, 0
    for seg in res.segments:
        if seg.goal.attached is None or seg.goal.attached.shape != "box":
            continue
        q = seg.stream.q
        lim = pipe.speed_limits.for_segment(pipe.robot, seg.goal.payload_kg).speed_limit(
            pipe.checker_for(seg.goal.attached, seg.goal.allow).region_distances(q), len(q))
        step_lim = np.minimum(lim[1:], lim[:-1])
        near_steps += int((step_lim < 1.0).sum())
        worst = max(worst, float((_object_corner_speeds(seg) / step_lim).max()))
    return worst, near_steps


def test_carried_object_farthest_point_keeps_the_near_user_speed_limit(monkeypatch):
    """The hanger (a 0.42 m wide box) brought to the user's hand: each corner's speed stays within
    the region's limit near the user. Limiting the TCP alone lets the corners go 2x faster."""
    import planner.stages as stages_module

    p = Planner()
    res = p.plan({"adl": "closet_hanger", "seed": 0})
    assert res.ok, res.error
    ratio, near = _carry_ratio(p, res)
    assert near > 100  # the carry really passes near the user
    assert ratio <= 1.0 + 1e-6
    monkeypatch.setattr(stages_module, "speed_points", lambda attached: ((0.0, 0.0, 0.0),))
    tcp_only = Planner()
    res_tcp = tcp_only.plan({"adl": "closet_hanger", "seed": 0})
    assert res_tcp.ok
    assert _carry_ratio(tcp_only, res_tcp)[0] > 1.2


# -- repair of a stream that fails verification -------------------------------------------------------
def _verify_failing_first(monkeypatch, reason, n_fail=1):
    """The real verifier, except that its first ``n_fail`` verdicts are turned into ``reason``
    failures (as the smoothed stream of a free path can fail where the polyline did not)."""
    import planner.stages as stages_module

    real = stages_module.verify
    calls = []

    def verify(stream, *args, **kwargs):
        rep = real(stream, *args, **kwargs)
        calls.append(stream)
        if len(calls) <= n_fail:
            return replace(rep, ok=False, reason=reason, detail=f"setpoint 9: injected {reason}", facts={"setpoint": 9})
        return rep

    monkeypatch.setattr(stages_module, "verify", verify)
    return real, calls


def test_a_stream_failing_verification_is_repaired_by_a_tighter_retime(monkeypatch):
    from planner.verification import verify

    plain = Planner().plan({"joints": GOAL_JOINTS, "seed": 3})
    _real, calls = _verify_failing_first(monkeypatch, "collision")
    res = Planner().plan({"joints": GOAL_JOINTS, "seed": 3})
    assert res.ok, res.error
    assert len(calls) == 2 and res.segments[0].repairs == ("collision: setpoint 9: injected collision",)
    assert res.to_dict()["segments"][0]["repairs"] == ["collision: setpoint 9: injected collision"]
    # the repaired stream is the tighter, slower retime of the same path, and it verifies for real
    assert res.stream.duration > plain.stream.duration
    np.testing.assert_allclose(res.stream.q[-1], GOAL_JOINTS, atol=1e-6)
    lim = RobotModel.default().limits
    assert verify(res.stream, RobotModel.default(), lim, 0.0, CollisionChecker("default"), np.array(GOAL_JOINTS)).ok


def test_cartesian_chains_are_splined_and_their_tight_retime_is_blended(monkeypatch):
    """The shape each segment's path is built with: a spline for an IK chain (kind "cartesian"), blends for
    a free move; the repair's tight retime of a chain blends at a quarter of the deviation bound."""
    import planner.parameterization as param_module
    import planner.stages as stages_module

    real_build, built = param_module.build_path, []

    def build_path(W, options):
        path = real_build(W, options)
        built.append((len(W), options.shape, options.max_deviation_rad, path.shape))
        return path

    monkeypatch.setattr(param_module, "build_path", build_path)
    res = Planner().plan({"adl": "table_pick", "seed": 1})
    assert res.ok, res.error
    kinds = [s.path.kind for s in res.segments]
    assert "cartesian" in kinds and "direct" in kinds
    bound = param_module.ParameterizationOptions().path.max_deviation_rad
    for s, (n, asked, dev, got) in zip(res.segments, built, strict=True):
        assert n == len(s.path.waypoints)
        assert (asked, got) == (("spline", "spline") if s.path.kind == "cartesian" else ("blend", "blend"))
        assert dev == bound

    # the second segment (the approach, a chain) fails its first verification: retimed tight, with blends
    real_verify, calls = stages_module.verify, []

    def verify(stream, *args, **kwargs):
        rep = real_verify(stream, *args, **kwargs)
        calls.append(stream)
        return replace(rep, ok=False, reason="collision", detail="injected", facts={}) if len(calls) == 2 else rep

    monkeypatch.setattr(stages_module, "verify", verify)
    built.clear()
    res = Planner().plan({"adl": "table_pick", "seed": 1})
    assert res.ok, res.error
    assert res.segments[1].path.kind == "cartesian"
    assert res.segments[1].repairs == ("collision: injected",)
    assert built[1][1:] == ("spline", bound, "spline") and built[2][1:] == ("blend", bound / 4, "blend")


def test_repair_replans_a_free_move_when_retiming_is_not_enough(monkeypatch, blocked_scene):
    _real, calls = _verify_failing_first(monkeypatch, "collision", n_fail=2)
    res = Planner().plan({"joints": GOAL_JOINTS, "scene": blocked_scene, "seed": 11, "time_budget_s": 3.0})
    assert res.ok, res.error
    assert len(calls) == 3 and len(res.segments[0].repairs) == 2
    assert CollisionChecker(blocked_scene).states_valid(res.stream.q).all()


def test_a_failure_repair_cannot_fix_is_reported_at_once(monkeypatch):
    _real, calls = _verify_failing_first(monkeypatch, "goal_not_reached", n_fail=10)
    res = Planner().plan({"joints": GOAL_JOINTS, "seed": 3})
    assert not res.ok and res.reason == "goal_not_reached" and len(calls) == 1
    assert res.error["detail"]["setpoint"] == 9


def test_repairs_stop_with_the_first_failure_when_none_verifies(monkeypatch):
    _real, calls = _verify_failing_first(monkeypatch, "collision", n_fail=10)
    res = Planner().plan({"joints": GOAL_JOINTS, "seed": 3})
    assert not res.ok and res.reason == "collision"
    assert 2 <= len(calls) <= 4  # the plan and its repairs, each once
    assert "injected collision" in res.error["message"]


# -- the stages ------------------------------------------------------------------------------------
def test_the_pipeline_is_its_list_of_stages_run_in_order(planner, joint_plan):
    """The segment stages run by hand, one ``run`` after the other over an immutable work value, give
    the plan's own setpoints to the bit; the plan's per-stage times are keyed by the stages' names."""
    from planner.stages import SegmentWork, run_stages

    pipe = planner.pipeline()
    assert [s.name for s in pipe.stages] == ["ik", "path", "parameterize", "setpoints", "verify", "verify", "stop"]
    seg = joint_plan.segments[0]
    timing: dict = {}
    work = SegmentWork(seg.goal, pipe.segment_checker(seg.goal), np.array(HOME), PlannerSettings(seed=3))
    done = run_stages(pipe.segment_stages, work, timing)
    assert work.stream is None and done.report.ok  # each stage returns a new value
    np.testing.assert_array_equal(done.stream.q, joint_plan.stream.q)
    np.testing.assert_array_equal(done.stream.qdd, joint_plan.stream.qdd)
    assert set(timing) == set(seg.timing_ms) == {"ik", "path", "parameterize", "setpoints", "verify"}
    assert set(joint_plan.timing_ms) == {s.name for s in pipe.stages} | {"total"}
    assert joint_plan.to_dict()["status"] == "success"


def test_a_stage_s_failure_is_placed_at_that_stage_and_its_status_is_on_the_wire(planner):
    far = planner.plan({"pose": {"position": [1.6, 0.0, 0.3], "rpy": [math.pi, 0, 0]}, "seed": 1})
    assert far.to_dict()["status"] == "goal_failed" and far.failure.stage == "ik"


def test_stage_results_hold_read_only_arrays(joint_plan):
    """A verified stream cannot be changed through the result's arrays (the frozen types are deep)."""
    seg = joint_plan.segments[0]
    arrays = [joint_plan.stream.q, joint_plan.stream.qd, joint_plan.stream.qdd, joint_plan.stream.t, joint_plan.tau,
              seg.path.waypoints, seg.report.tau, seg.goal.joints, seg.stream.jerk]
    for a in arrays:
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        seg.goal_candidates.configurations[0][0] = 0.0


def test_the_payload_caches_are_bounded():
    """A client sending many payloads grows no worker without bound; each model still carries its payload
    (pinocchio's total mass: the arm's and tool's, plus the payload)."""
    import pinocchio as pin

    from planner.robot_model import MAX_PAYLOAD_MODELS

    robot = RobotModel.default().with_tool(RobotModel.default().tool)  # a fresh instance: its own cache
    pipe = PlanningPipeline(robot, CollisionChecker("default", robot))
    base = pin.computeTotalMass(robot.pin_model_with_payload(0.0))
    for k in range(3 * MAX_PAYLOAD_MODELS):
        m = robot.pin_model_with_payload(0.05 * k)
        assert pin.computeTotalMass(m) == pytest.approx(base + 0.05 * k, abs=1e-9)
        pipe.dynamics_for(0.05 * k)
    assert len(robot.__dict__["_payload_models"]) == MAX_PAYLOAD_MODELS
    assert pipe._dynamics.cache_info().currsize == MAX_PAYLOAD_MODELS
    assert pipe.dynamics_for(0.05) is pipe.dynamics_for(0.05)  # one per payload while kept


def test_warm_kernels_cover_the_read_only_arrays_of_a_plan(planner):
    """numba compiles a kernel again for a read-only array; ``kernels.warm()`` (``make warm``) compiles
    those twins too, so a plan after it compiles no kernel for its read-only results."""
    from numba import types
    from numba.core.registry import CPUDispatcher

    import planner.kernels as K
    from planner.kernels import distances, dynamics, frames, geometry, topp

    def signatures():
        return {(m.__name__, n): set(getattr(m, n).signatures) for m in (geometry, frames, distances, dynamics, topp) for n in dir(m)
                if isinstance(getattr(m, n), CPUDispatcher)}

    K.warm()
    before = signatures()
    assert planner.plan({"adl": "table_pick", "seed": 1}).ok
    twins = []
    for key, sigs in signatures().items():
        for sig in sigs - before[key]:
            writable = tuple(t.copy(readonly=False) if isinstance(t, types.Array) else t for t in sig)
            if writable != sig and writable in before[key]:
                twins.append(f"{key[1]}{sig}")
    assert not twins, twins


def test_read_only_results_leave_the_caller_s_arrays_as_they_were():
    from planner.stages import SegmentGoal as Goal

    joints = np.array(GOAL_JOINTS)
    g = Goal("free", "g", joints=joints, poses=(np.eye(4),))
    assert not g.joints.flags.writeable and not g.poses[0].flags.writeable and np.shares_memory(g.joints, joints)
    joints[0] = 0.5  # the caller's array is still its own
    assert joints.flags.writeable
