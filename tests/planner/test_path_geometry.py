"""The path shapes: a Cartesian segment's dense IK chain as a C2 spline, within the blend's bound."""

from __future__ import annotations

import numpy as np
import pytest

from core.arm import DT
from planner import Planner
from planner.kinematics import Kinematics
from planner.parameterization import ParameterizationOptions, parameterize
from planner.path_geometry import PathOptions, build_path
from planner.robot_model import RobotModel

KIN = Kinematics()
LIM = RobotModel.default().limits.arrays()


@pytest.fixture(scope="module")
def plans():
    """pen_draw and door_open at seed 1, each planned once for the module."""
    planner = Planner()
    out = {adl: planner.plan({"adl": adl, "seed": 1}) for adl in ("pen_draw", "door_open")}
    for res in out.values():
        assert res.ok, res.error
    return out


@pytest.fixture(scope="module")
def chains(plans):
    """The Cartesian segments' waypoints (IK chains) of the two ADLs: straight approaches and lifts, a door's
    arcs, and a drawn rectangle's four lines, by label."""
    out = {s.goal.label: s.path.waypoints for res in plans.values() for s in res.segments if s.path.kind == "cartesian"}
    assert sum("rectangle" in k for k in out) == 4 and len(out) >= 9
    return out


@pytest.fixture(scope="module")
def pen_plan(plans):
    return plans["pen_draw"]


def _polyline_distance(P, W):
    """Brute force: each point's distance from the nearest leg of the polyline through W."""
    best = np.full(len(P), np.inf)
    for A, B in zip(W[:-1], W[1:]):
        u = np.clip((P - A) @ (B - A) / np.dot(B - A, B - A), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(P - (A + u[:, None] * (B - A)), axis=1))
    return best


def _dense(path, per_piece=60):
    x = path._pp[0].x
    return np.unique(np.concatenate([np.linspace(a, b, per_piece) for a, b in zip(x[:-1], x[1:])]))


def test_spline_of_an_ik_chain_is_c2_exact_at_its_ends_and_inside_the_bound(chains):
    bound = PathOptions().max_deviation_rad
    for label, W in chains.items():
        path = build_path(W, PathOptions(shape="spline"))
        assert path.shape == "spline", label
        a, b = path.path_interval
        np.testing.assert_allclose(path(a), W[0], atol=1e-12)
        np.testing.assert_allclose(path(b), W[-1], atol=1e-12)
        # every waypoint is passed through (an interpolating spline)
        np.testing.assert_allclose(path(path._pp[0].x), W, atol=1e-12)
        # three times denser than the measurement, against the whole polyline
        true_dev = _polyline_distance(path(_dense(path)), W).max()
        assert true_dev <= bound and true_dev <= 1.02 * path.deviation_rad + 1e-12, label
        for x in path._pp[0].x[1:-1]:  # C2 at every knot: left and right limits agree
            for order in range(3):
                np.testing.assert_allclose(path(x - 1e-9, order), path(x + 1e-9, order), atol=1e-5)


def test_the_splined_tcp_stays_on_the_cartesian_line(chains):
    """The TCP of the spline (independent FK at dense samples) against the TCP polyline of the IK chain:
    within 0.05 mm of it, on straight lines and on the door's arcs."""
    for label, W in chains.items():
        path = build_path(W, PathOptions(shape="spline"))
        P = KIN.tcp_batch(path(_dense(path, 20)))[:, :3, 3]
        Wt = KIN.tcp_batch(W)[:, :3, 3]
        assert _polyline_distance(P, Wt).max() < 5e-5, label


def test_the_drawn_rectangle_has_sharp_corners_on_the_board(pen_plan):
    """Every 4 ms setpoint of the drawing (independent FK) lies within 0.05 mm of the rectangle's four
    lines and in the board's plane; the pen is at rest at each corner, so no corner is rounded or overshot."""
    lines = [s for s in pen_plan.segments if s.goal.label.startswith("draw a rectangle")]
    assert [s.goal.label for s in lines] == [f"draw a rectangle (line {i} of 4)" for i in range(1, 5)]
    ends = [KIN.tcp(s.stream.q[0])[:3, 3] for s in lines] + [KIN.tcp(lines[-1].stream.q[-1])[:3, 3]]
    corners = np.array(ends)
    np.testing.assert_allclose(corners[0], corners[-1], atol=1e-3)  # closed
    side = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    np.testing.assert_allclose(side, 0.25, atol=1e-3)
    P = np.concatenate([KIN.tcp_batch(s.stream.q)[:, :3, 3] for s in lines])
    assert _polyline_distance(P, corners).max() < 5e-5
    c = corners[:4].mean(axis=0)
    normal = np.linalg.svd(corners[:4] - c)[2][2]
    assert np.abs((P - c) @ normal).max() < 5e-5
    for s in lines:  # from rest to rest
        assert np.abs(s.stream.qd[[0, -1]]).max() < 1e-6


def test_a_spline_beyond_the_bound_falls_back_to_the_blended_path():
    """Long legs at sharp corners: the natural spline swings far from the polyline; the bound is kept by
    blending instead."""
    W = np.array([[0.0] * 6, [0.8, -0.3, -0.5, 0.4, 0.6, 0.2], [1.2, 0.2, -1.0, -0.3, 1.0, -0.5], [0.5, 0.3, -0.4, 0.0, 0.5, 0.0]])
    for bound in (0.005, 0.02):
        path = build_path(W, PathOptions(shape="spline", max_deviation_rad=bound))
        assert path.shape == "blend"
        assert _polyline_distance(path(_dense(path)), W).max() <= bound * (1 + 1e-6)
    loose = build_path(W, PathOptions(shape="spline", max_deviation_rad=10.0))  # a bound it meets
    assert loose.shape == "spline" and loose.deviation_rad > 0.02


def test_splined_chains_time_faster_with_the_same_limits_on_every_sample(chains):
    """The same waypoints, the same limits: the spline's smooth curvature lets TOPP-RA go faster than the
    blends' bursts (in total over the chains, and on each drawn line by over 25 %), and its reference
    (sampled every 4 ms, derivatives by finite differences) stays inside the limits' margins."""
    totals = {"blend": 0.0, "spline": 0.0}
    for label, W in chains.items():
        got = {}
        for shape in totals:
            opts = ParameterizationOptions(path=PathOptions(shape=shape))
            traj = parameterize(W, payload_kg=0.2, options=opts)
            assert traj.path.shape == shape
            got[shape] = traj.duration
            totals[shape] += traj.duration
            if shape == "spline":
                t = np.arange(0.0, traj.duration + DT, DT)
                q, qd, qdd = traj.sample(t)
                np.testing.assert_allclose(np.gradient(q, DT, axis=0)[2:-2], qd[2:-2], atol=2e-3)
                assert np.all(np.abs(qd) <= 0.98 * LIM["velocity"] + 1e-9)
                assert np.all(np.abs(qdd) <= 0.98 * LIM["acceleration"] + 1e-6)
                jerk = np.diff(qdd, axis=0) / DT
                assert np.all(np.abs(jerk) <= 0.9 * LIM["jerk"] * 1.001), label
        if "rectangle" in label:
            assert got["spline"] < 0.75 * got["blend"]
    assert totals["spline"] < 0.9 * totals["blend"]
