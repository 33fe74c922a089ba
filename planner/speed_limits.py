"""Near-user speed limits: the policy of how fast the TCP and a carried object may move near the user.

Per body region (the collision checker's region distances, m), a maximum point speed (m/s):
``RegionSpeedLimits``; its defaults and their derivation from ISO/TS 15066 (the transient contact
speed of ``permissible_contact_speed``, the face limit for an arm and payload of
``face_speed_limit``) are in docs/SAFETY.md. The time parameterization enforces the limits
(``planner.parameterization``) and the verification checks every setpoint against them
(``planner.verification``).
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Callable, Mapping

import numpy as np

from core.errors import InvalidInput

from .robot_model import RobotModel

RegionDistanceFn = Callable[[np.ndarray], Mapping[str, np.ndarray]]
SpeedLimitFn = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class RegionSpeedLimits:
    """Max TCP (and carried-object) speed, m/s, when the arm is within ``near_m`` of a body region.

    Defaults (derivation in docs/SAFETY.md): 0.15 m/s near the head and face (a transient face
    contact stays below ISO/TS 15066's 65 N), 0.25 m/s near any other region the distance
    function reports (ISO 10218 reduced speed), and the xArm's 1 m/s TCP maximum elsewhere.
    """

    near_m: float = 0.30
    per_region_mps: tuple[tuple[str, float], ...] = (("head", 0.15), ("face", 0.15))
    body_mps: float = 0.25
    elsewhere_mps: float = 1.0

    def limit_for_region(self, region: str) -> float:
        return dict(self.per_region_mps).get(region, self.body_mps)

    def speed_limit(self, distances: Mapping[str, np.ndarray], n: int | None = None) -> np.ndarray:
        """(N,) allowed speed for N states given each region's (N,) distance: the strictest that is near.

        With no region (a scene without a modelled user) every state gets ``elsewhere_mps``; then
        ``n``, the number of states, must be given."""
        if not distances and n is not None:
            return np.full(int(n), float(self.elsewhere_mps))
        n = _common_length(distances)
        out = np.full(n, float(self.elsewhere_mps))
        for region, d in distances.items():
            near = np.asarray(d, dtype=float) < self.near_m
            out = np.where(near, np.minimum(out, self.limit_for_region(region)), out)
        return out

    def near_regions(self, distances: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {r: np.asarray(d, dtype=float) < self.near_m for r, d in distances.items()}

    def for_segment(self, robot: RobotModel, payload_kg: float, cap_mps: float | None = None) -> "RegionSpeedLimits":
        """These limits, with head/face tightened when a heavy payload raises the effective mass
        above what keeps a face contact under ISO/TS 15066's 65 N (docs/SAFETY.md), and every
        limit at most ``cap_mps`` (a segment's own cap)."""
        face = face_speed_limit(robot, payload_kg)
        cap = math.inf if cap_mps is None else float(cap_mps)
        regions = tuple((r, min(v, face, cap) if r in ("head", "face") else min(v, cap)) for r, v in self.per_region_mps)
        return replace(self, per_region_mps=regions, body_mps=min(self.body_mps, cap), elsewhere_mps=min(self.elsewhere_mps, cap))


def permissible_contact_speed(force_n: float, stiffness_n_per_m: float, body_mass_kg: float, robot_mass_kg: float) -> float:
    """ISO/TS 15066 Annex A transient contact: v = F / sqrt(mu k), mu = reduced mass of body region and robot (docs/SAFETY.md)."""
    mu = 1.0 / (1.0 / body_mass_kg + 1.0 / robot_mass_kg)
    return force_n / math.sqrt(mu * stiffness_n_per_m)


def face_speed_limit(robot: RobotModel, payload_kg: float, force_n: float = 65.0, stiffness_n_per_m: float = 75e3, head_mass_kg: float = 4.4) -> float:
    """Face contact speed for this arm and payload: robot effective mass M/2 + payload (ISO/TS 15066 A.3), M = links + tool."""
    moving = sum(li.mass for li in robot.inertials) + robot.tool.mass
    return permissible_contact_speed(force_n, stiffness_n_per_m, head_mass_kg, moving / 2.0 + payload_kg)


def _common_length(distances: Mapping[str, np.ndarray]) -> int:
    lengths = {len(np.atleast_1d(d)) for d in distances.values()}
    if len(lengths) != 1:
        raise InvalidInput(f"region distances must all have one length per state, got lengths {sorted(lengths)}")
    return lengths.pop()


def near_cutoff(region_distances: Callable, limits: RegionSpeedLimits) -> dict:
    """``{"near_m": limits.near_m}`` when the distance function takes a ``near_m`` (the collision
    checker's: values at or above it may be looser lower bounds, which changes no limit here, as
    only ``d < near_m`` is read), else ``{}``."""
    return {"near_m": float(limits.near_m)} if _takes_near(getattr(region_distances, "__func__", region_distances)) else {}


@lru_cache(maxsize=64)
def _takes_near(fn: Callable) -> bool:
    try:
        return "near_m" in inspect.signature(fn).parameters
    except (TypeError, ValueError):  # a callable without a signature
        return False


def speed_limit_fn(region_distances: RegionDistanceFn, limits: RegionSpeedLimits) -> SpeedLimitFn:
    """Compose the caller's distance function with the per-region limits: Q (N,6) -> (N,) m/s."""
    near = near_cutoff(region_distances, limits)

    def fn(Q):
        Q = np.atleast_2d(Q)
        return limits.speed_limit(region_distances(Q, **near), len(Q))

    return fn

