"""The leaf package's rotation conversions (core/rotations.py) give pinocchio's results bit for bit
(signed zeros included), so poses print the same digits as when pinocchio computed them; and the
scene data loads without pinocchio."""

from __future__ import annotations

import math
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

from core.rotations import matrix_quaternion, matrix_rpy, quaternion_matrix, rpy_matrix

ROOT = Path(__file__).resolve().parent.parent
N = 20000
SPECIAL = [0.0, -0.0, math.pi, -math.pi, math.pi / 2, -math.pi / 2, 1e-12, -1e-12]


def _same(a, b) -> bool:
    return np.asarray(a, dtype=float).tobytes() == np.asarray(b, dtype=float).tobytes()


def _angles(rng: random.Random) -> list[float]:
    return [rng.choice(SPECIAL) if rng.random() < 0.15 else rng.uniform(-4.0, 4.0) for _ in range(3)]


def test_rpy_to_matrix_and_back():
    rng = random.Random(0)
    for _ in range(N):
        rpy = _angles(rng)
        R = pin.rpy.rpyToMatrix(*rpy)
        assert _same(rpy_matrix(*rpy), R), rpy
        assert _same(matrix_rpy(R), pin.rpy.matrixToRpy(R)), rpy


def test_quaternion_to_matrix_and_back():
    rng = random.Random(1)
    for _ in range(N):
        q = [rng.choice([0.0, -0.0, 1.0, 0.5]) if rng.random() < 0.2 else rng.uniform(-1.0, 1.0) for _ in range(4)]
        assert _same(quaternion_matrix(*q), pin.Quaternion(*q).toRotationMatrix()), q
        R = pin.rpy.rpyToMatrix(*_angles(rng))
        if rng.random() < 0.3:  # FK output: orthonormal to rounding only
            R = R + np.array([[rng.uniform(-1e-7, 1e-7) for _ in range(3)] for _ in range(3)])
        ref = pin.Quaternion(R)
        ref.normalize()
        assert _same(matrix_quaternion(R), (ref.w, ref.x, ref.y, ref.z)), R
        u = np.array(q) / (np.linalg.norm(q) or 1.0)
        Ru = pin.Quaternion(*u).toRotationMatrix()
        assert _same(matrix_rpy(Ru), pin.rpy.matrixToRpy(Ru)), u


def test_the_scene_data_loads_without_pinocchio():
    code = ("import sys, collision_models.loader, core.requests; "
            "sys.exit('pinocchio' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:] or "collision_models / core loaded pinocchio"
