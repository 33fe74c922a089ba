"""A simulated arm that is not the model: a seeded, configurable mismatch of the MuJoCo plant.

The plant is compiled from the same URDF as the controller's feed-forward (pinocchio), so with no
mismatch the computed-torque controller tracks almost perfectly and model error never shows. A
real xArm6 differs from its model; ``PlantMismatch`` gives the plant

* link masses off by a factor drawn uniformly in ``1 +- mass_rel`` per link (rotational inertia
  scaled with the mass), and centres of mass moved by up to ``com_rel`` of their distance from the
  link frame's origin, per coordinate;
* joint friction (MuJoCo ``frictionloss``, N m, Coulomb) and viscous damping (N m s/rad), given
  for joints 1-2 and scaled down the arm with its drive sizes (``DRIVE_SCALE``);
* an actuation delay of ``delay_cycles`` 4 ms cycles: the torque computed in a cycle is applied
  that many cycles later, as a real drive's command latency.

The controller (``clients/sim_arm.py: MujocoBackend``) does not know any of it. The draws depend on
``seed`` only, so a run is repeatable; ``PlantMismatch.draw`` reports them (docs/RELIABILITY.md
states the tracking error they cause).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np


# Friction and damping per joint relative to joints 1-2 (the xArm6's base drives are the largest;
# with one value for all, the wrist's small inertia would turn it into a large, unrealistic error).
DRIVE_SCALE = np.array([1.0, 1.0, 0.5, 0.1, 0.1, 0.02])


@dataclass(frozen=True)
class PlantMismatch:
    seed: int = 0
    mass_rel: float = 0.10
    com_rel: float = 0.10
    friction_nm: float = 0.05  # joints 1-2; DRIVE_SCALE for the others
    damping_nms: float = 0.1
    delay_cycles: int = 1

    @staticmethod
    def ideal() -> "PlantMismatch":
        """The plant equal to the model (what the sim arm was before)."""
        return PlantMismatch(mass_rel=0.0, com_rel=0.0, friction_nm=0.0, damping_nms=0.0, delay_cycles=0)

    def validate(self) -> None:
        bad = [name for name, v, hi in (("mass_rel", self.mass_rel, 0.5), ("com_rel", self.com_rel, 0.5),
                                         ("friction_nm", self.friction_nm, 10.0), ("damping_nms", self.damping_nms, 10.0),
                                         ("delay_cycles", self.delay_cycles, 10))
               if not (np.isfinite(v) and 0 <= v <= hi)]
        if bad or int(self.delay_cycles) != self.delay_cycles:
            raise ValueError(f"plant mismatch out of range: {', '.join(bad) or 'delay_cycles'} "
                             "(mass/com 0..0.5, friction/damping 0..10, delay 0..10 whole cycles)")

    def draw(self, n_links: int) -> dict[str, np.ndarray]:
        """The seeded factors: per link a mass factor and a CoM factor per coordinate."""
        rng = np.random.default_rng(self.seed)
        return {"mass_factor": 1.0 + rng.uniform(-self.mass_rel, self.mass_rel, n_links),
                "com_shift": rng.uniform(-self.com_rel, self.com_rel, (n_links, 3))}

    def apply(self, model) -> dict[str, Any]:
        """Change a compiled MuJoCo model of the arm in place (bodies 1.., one dof per joint)."""
        self.validate()
        bodies = np.arange(1, model.nbody)
        d = self.draw(len(bodies))
        mass0 = model.body_mass[bodies].copy()
        ipos0 = model.body_ipos[bodies].copy()
        model.body_mass[bodies] = mass0 * d["mass_factor"]
        model.body_inertia[bodies] = model.body_inertia[bodies] * d["mass_factor"][:, None]
        # a shift of up to com_rel of the CoM's distance from the link origin, in each coordinate
        reach = np.linalg.norm(ipos0, axis=1, keepdims=True)
        model.body_ipos[bodies] = ipos0 + d["com_shift"] * reach
        model.dof_frictionloss[:] = self.friction_nm * DRIVE_SCALE
        model.dof_damping[:] = self.damping_nms * DRIVE_SCALE
        return {"seed": self.seed, "model_mass_kg": mass0, "plant_mass_kg": model.body_mass[bodies].copy(),
                "model_com_m": ipos0, "plant_com_m": model.body_ipos[bodies].copy(),
                "friction_nm": model.dof_frictionloss.copy(), "damping_nms": model.dof_damping.copy(),
                "delay_cycles": int(self.delay_cycles)}


class ActuationDelay:
    """Holds each cycle's torque for ``cycles`` cycles (the first torque fills the line: no start-up jolt)."""

    def __init__(self, cycles: int):
        self.cycles = int(cycles)
        self._line: deque[np.ndarray] = deque()

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        if self.cycles == 0:
            return tau
        if not self._line:
            self._line.extend([tau.copy()] * self.cycles)
        self._line.append(tau.copy())
        return self._line.popleft()
