"""collision_models.geometry: signed distances that always return.

python-fcl's signed distance (GJK + EPA) never returns for some deep penetrations whose axes
(nearly) coincide. These tests run each case in a child process with a timeout, so that a
regression fails here instead of hanging the suite. Oracles: closed forms computed here by hand,
and python-fcl's own signed distance on poses where it returns.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import fcl
import numpy as np
import pytest

from collision_models.geometry import body_axis, fcl_object, signed_distance
from collision_models.spec import BodySpec
from core.poses import Pose

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _child(code: str, timeout_s: float = 120.0) -> dict:
    """Run ``code`` in a fresh interpreter; it prints one JSON line. A hang fails the test."""
    env = dict(os.environ, PYTHONPATH=ROOT)
    try:
        out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                             timeout=timeout_s, env=env, cwd=ROOT)
    except subprocess.TimeoutExpired:
        pytest.fail(f"did not return within {timeout_s:.0f} s (python-fcl signed distance hang)")
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


# (name, shape a, size a, centre a, shape b, size b, centre b): both bodies with their axis along z
DEGENERATE = [
    ("sphere at a capsule's end point", "capsule", (0.065, 0.1), (0, 0, 0.05), "sphere", (0.02,), (0, 0, 0)),
    ("sphere 0.5 mm from a capsule's end point", "capsule", (0.065, 0.1), (0, 0, 0.05), "sphere", (0.02,), (0.0003, 0.0004, 0)),
    ("concentric spheres", "sphere", (0.05,), (0, 0, 0), "sphere", (0.02,), (0, 0, 0)),
    ("coaxial capsules", "capsule", (0.065, 0.1), (0, 0, 0), "capsule", (0.02, 0.1), (0, 0, 0.1)),
    ("capsule coaxial with a cylinder", "capsule", (0.065, 0.1), (0, 0, 0), "cylinder", (0.02, 0.1), (0, 0, 0)),
    ("cylinder coaxial with a capsule", "cylinder", (0.065, 0.1), (0, 0, 0), "capsule", (0.02, 0.1), (0, 0, 0)),
    ("coaxial cylinders", "cylinder", (0.065, 0.1), (0, 0, 0), "cylinder", (0.02, 0.1), (0, 0, 0)),
]


def _body(name, shape, size, centre) -> BodySpec:
    return BodySpec(name, shape, tuple(float(v) for v in size), Pose(tuple(float(v) for v in centre), (1, 0, 0, 0)), 0.0, "environment")


def _axis_distance(sa, za, sb, zb) -> float:
    """Closed form for two z-axis spheres/capsules: distance of the axis segments minus the radii."""
    def seg(size, c):
        h = size[1] / 2 if len(size) > 1 else 0.0
        return np.array(c, float) - [0, 0, h], np.array(c, float) + [0, 0, h]
    (a0, a1), (b0, b1) = seg(sa, za), seg(sb, zb)
    # brute force over a fine parameter grid: independent of the product's segment distance
    s = np.linspace(0, 1, 2001)
    pa = a0 + s[:, None] * (a1 - a0)
    pb = b0 + s[:, None] * (b1 - b0)
    d = np.min(np.linalg.norm(pa[:, None] - pb[None], axis=2))
    return float(d) - sa[0] - sb[0]


def test_signed_distance_returns_on_degenerate_penetrations():
    res = _child(f"""
        import json
        from collision_models.geometry import body_axis, fcl_object, signed_distance
        from collision_models.spec import BodySpec
        from core.poses import Pose
        out = {{}}
        for name, sa, za, ca, sb, zb, cb in {DEGENERATE!r}:
            A = BodySpec("a", sa, za, Pose(tuple(map(float, ca)), (1, 0, 0, 0)), 0.0, "environment")
            B = BodySpec("b", sb, zb, Pose(tuple(map(float, cb)), (1, 0, 0, 0)), 0.0, "environment")
            out[name] = signed_distance(fcl_object(A), fcl_object(B), body_axis(sa, za, A.matrix()), body_axis(sb, zb, B.matrix()))
        print(json.dumps(out))
    """)
    for name, sa, za, ca, sb, zb, cb in DEGENERATE:
        d = res[name]
        assert d < 0, name  # the sign is exact in every case
        if "cylinder" not in (sa, sb):
            assert d == pytest.approx(_axis_distance(za, ca, zb, cb), abs=1e-6), name


def test_signed_distance_equals_python_fcl_where_it_returns():
    """Random poses away from the degenerate ones: the closed form (spheres/capsules) and the cylinder
    path give python-fcl's signed distance when apart; in contact, the sign agrees."""
    rng = np.random.default_rng(11)
    shapes = {"sphere": lambda: (rng.uniform(0.01, 0.08),), "capsule": lambda: (rng.uniform(0.01, 0.08), rng.uniform(0.02, 0.3)),
              "cylinder": lambda: (rng.uniform(0.01, 0.08), rng.uniform(0.02, 0.3)), "box": lambda: tuple(rng.uniform(0.02, 0.3, 3))}
    dreq = fcl.DistanceRequest(enable_signed_distance=True)
    kinds = list(shapes)
    counts = {"apart": 0, "contact": 0}
    for t in range(600):
        sa, sb = kinds[t % 4], kinds[(t // 4) % 4]
        A = BodySpec("a", sa, shapes[sa](), Pose(tuple(rng.uniform(-0.15, 0.15, 3)), tuple(_unit(rng))), 0.0, "environment")
        B = BodySpec("b", sb, shapes[sb](), Pose(tuple(rng.uniform(-0.15, 0.15, 3)), tuple(_unit(rng))), 0.0, "environment")
        oa, ob = fcl_object(A), fcl_object(B)
        d = signed_distance(oa, ob, body_axis(sa, A.size, A.matrix()), body_axis(sb, B.size, B.matrix()))
        ref = fcl.distance(oa, ob, dreq, fcl.DistanceResult())
        if ref > 1e-4:
            counts["apart"] += 1
            # python-fcl's GJK overestimates capsule distances slightly (collision.py: _exact_pair)
            assert d == pytest.approx(ref, abs=1e-6 + 2e-3 * ref), (sa, sb, t)
            assert d <= ref + 1e-6, (sa, sb, t)
        elif ref < -1e-4:
            counts["contact"] += 1
            assert d < 0, (sa, sb, t)
            if "cylinder" not in (sa, sb):
                assert d == pytest.approx(ref, abs=1e-4), (sa, sb, t)
    assert min(counts.values()) > 50, counts


def _unit(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.mark.parametrize("body", [
    {"shape": "sphere", "size": [0.02], "position": [0, 0, 0]},  # centred on the base capsule's end point
    {"shape": "cylinder", "size": [0.02, 0.1], "position": [0, 0, 0.065]},  # coaxial with the base
])
def test_a_body_inside_the_arm_base_is_refused_not_hung(body):
    """A hand-written scene with a small body inside the arm's base: the checker refuses it as a
    scene error naming link_base (it used to hang in python-fcl's signed distance)."""
    res = _child(f"""
        import json
        from collision_models.spec import BodySpec, SceneSpec
        from planner.collision import CollisionChecker
        from core.errors import SceneError
        from core.poses import Pose
        from planner.scene import Scene
        b = {body!r}
        spec = SceneSpec("inside", (BodySpec("probe", b["shape"], tuple(b["size"]), Pose(tuple(map(float, b["position"])), (1, 0, 0, 0)),
                                             0.0, "environment"),), Pose((0, 0, 0), (1, 0, 0, 0)), frame="base")
        try:
            CollisionChecker(Scene(spec))
            print(json.dumps({{"refused": False}}))
        except SceneError as e:
            print(json.dumps({{"refused": True, **{{k: e.detail[k] for k in ("arm_link", "body", "clearance_mm")}}}}))
    """)
    assert res["refused"], res
    assert res["arm_link"] in ("link_base", "link1") and res["body"] == "probe"
    assert res["clearance_mm"] < 0
    if body["shape"] == "sphere":
        # link_base: capsule r 65 mm from z 0 to 0.13; the sphere (r 20 mm) centred at its end point
        assert res["arm_link"] == "link_base"
        assert res["clearance_mm"] == pytest.approx(-(65 + 20), abs=0.1)
    assert math.isfinite(res["clearance_mm"])
