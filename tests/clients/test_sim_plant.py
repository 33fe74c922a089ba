"""The simulated plant is not the model (clients/sim_plant.py): seeded mass, centre-of-mass, friction,
damping and actuation-delay mismatch; tracking under it stays bounded, the arm's checks still hold."""

import dataclasses

import numpy as np
import pytest

from clients.invariants import InvariantMonitor
from clients.sim_arm import ArmController, MujocoBackend, Setpoint
from clients.sim_plant import DRIVE_SCALE, ActuationDelay, PlantMismatch
from planner.api import Planner
from planner.stopping import PathStopPlanner

TRACK_BOUND_RAD = 0.03  # stated in docs/RELIABILITY.md (measured <= 0.02 rad over three seeds and plans)


def test_ideal_plant_is_the_model_and_the_mismatch_changes_it_by_the_seeded_amounts():
    ideal = MujocoBackend()
    off = MujocoBackend(plant=PlantMismatch(seed=7))
    m0, m1 = ideal.model, off.model
    np.testing.assert_array_equal(ideal.plant["plant_mass_kg"], ideal.plant["model_mass_kg"])
    # the factors, drawn independently from the seed: U(0.9, 1.1) per link, then U(-0.1, 0.1) per CoM coordinate
    rng = np.random.default_rng(7)
    f = 1.0 + rng.uniform(-0.1, 0.1, 6)
    shift = rng.uniform(-0.1, 0.1, (6, 3))
    np.testing.assert_allclose(m1.body_mass[1:], m0.body_mass[1:] * f, rtol=1e-12)
    np.testing.assert_allclose(m1.body_inertia[1:], m0.body_inertia[1:] * f[:, None], rtol=1e-12)
    reach = np.linalg.norm(m0.body_ipos[1:], axis=1, keepdims=True)
    np.testing.assert_allclose(m1.body_ipos[1:], m0.body_ipos[1:] + shift * reach, atol=1e-15)
    ratio = m1.body_mass[1:] / m0.body_mass[1:]
    assert np.all(np.abs(ratio - 1) <= 0.1) and np.abs(ratio - 1).max() > 0.02
    np.testing.assert_allclose(m1.dof_frictionloss, 0.05 * DRIVE_SCALE)
    np.testing.assert_allclose(m1.dof_damping, 0.1 * DRIVE_SCALE)
    assert np.all(m0.dof_frictionloss == 0) and np.all(m0.dof_damping == 0)
    other = MujocoBackend(plant=PlantMismatch(seed=8)).model
    assert not np.allclose(other.body_mass, m1.body_mass)
    np.testing.assert_array_equal(MujocoBackend(plant=PlantMismatch(seed=7)).model.body_mass, m1.body_mass)


def test_actuation_delay_applies_each_torque_one_cycle_late():
    d = ActuationDelay(1)
    taus = [np.full(6, float(i)) for i in range(5)]
    out = [d(t) for t in taus]
    np.testing.assert_array_equal(out[0], taus[0])  # the first fills the line (no jolt at start)
    for i in range(1, 5):
        np.testing.assert_array_equal(out[i], taus[i - 1])
    assert ActuationDelay(0)(taus[3]) is taus[3]


@pytest.mark.parametrize("bad", [dict(mass_rel=-0.1), dict(com_rel=0.9), dict(friction_nm=float("nan")),
                                 dict(delay_cycles=1.5), dict(damping_nms=50.0)])
def test_out_of_range_mismatch_is_refused(bad):
    with pytest.raises(ValueError, match="plant mismatch out of range"):
        PlantMismatch(**bad).validate()


def _run(stream, plant, stop_at=None):
    be = MujocoBackend(q0=stream.q[0], plant=plant)
    ctl = ArmController(be)
    mon = InvariantMonitor(scene_doc=None)
    q, qd, qdd = stream.q, stream.qd, stream.qdd
    if stop_at is not None:  # the service's path-keeping stop mid-motion, streamed to the arm
        st = PathStopPlanner(q, qd, qdd).stop(stop_at).stream
        q, qd, qdd = (np.vstack([a[:stop_at], b]) for a, b in ((q, st.q), (qd, st.qd), (qdd, st.qdd)))
    errs, found = [], []
    for k in range(len(q)):
        ctl.cycle(Setpoint("x", k + 1, q[k], qd[k], qdd[k]))
        errs.append(ctl.tracking_error)
        found += mon.feed(q[k], qd[k], qdd[k], k + 1)
    for _ in range(250):
        ctl.cycle(None)
    return max(errs), float(np.abs(be.read()[0] - q[-1]).max()), ctl, found


def test_tracking_under_mismatch_stays_bounded_and_the_arm_checks_hold():
    s = Planner().plan({"joints": [0.5, -0.3, -0.5, 0.4, 0.3, 0.6], "seed": 3}).stream
    ideal, _, _, _ = _run(s, PlantMismatch.ideal())
    for seed in (0, 1, 2):
        track, final, ctl, found = _run(s, PlantMismatch(seed=seed), stop_at=len(s) // 2)
        print(f"\nseed {seed}: max tracking {track * 1e3:.2f} mrad (ideal plant {ideal * 1e3:.2f}), "
              f"after 1 s at rest {final * 1e3:.3f} mrad")
        assert track < TRACK_BOUND_RAD and final < 2e-3
        assert ctl.stats.rejected == 0 and ctl.stats.watchdog_stops == 0 and not ctl.backend.saturated
        assert found == [], found[:3]  # the arm's independent monitor: zero violations
    assert track > ideal  # the mismatch shows in the tracking


def test_mismatch_without_friction_or_delay_still_differs_from_the_model():
    plant = dataclasses.replace(PlantMismatch(seed=3), friction_nm=0.0, damping_nms=0.0, delay_cycles=0)
    be = MujocoBackend(plant=plant)
    assert not np.allclose(be.plant["plant_mass_kg"], be.plant["model_mass_kg"])


@pytest.mark.parametrize("flag, value", [("--mass-error", "0.9"), ("--actuation-delay", "-1"), ("--friction", "nan")])
def test_sim_arm_refuses_an_out_of_range_mismatch_before_it_starts(capsys, flag, value):
    import json

    from clients.cli import main

    code = main(["sim-arm", "--plant-seed", "0", flag, value, "--wait", "0.2", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 2 and doc["ok"] is False and doc["error"]["code"] == "invalid_arguments"
    assert flag.lstrip("-").split("-")[0] in doc["error"]["message"] or "plant mismatch" in doc["error"]["message"]
