"""Surface samples of primitives, shared by the brute-force distance oracles of the tests."""

from __future__ import annotations

import numpy as np


def box_surface_local(h, n: int) -> np.ndarray:
    """Points on the surface of a box of half-extents ``h`` (its own frame): an n x n grid per face."""
    g = np.linspace(-1, 1, n)
    U, V = np.meshgrid(g, g)
    pts = []
    for ax in range(3):
        o = [i for i in range(3) if i != ax]
        for sign in (-1, 1):
            P = np.zeros((U.size, 3))
            P[:, ax] = sign
            P[:, o[0]], P[:, o[1]] = U.ravel(), V.ravel()
            pts.append(P * h)
    return np.concatenate(pts)
