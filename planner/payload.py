"""The payload rule: the xArm6's rating is the load at the flange, so the tool counts (docs/MODEL.md).

One rule for every caller (the planner's refusal, the feasibility verdict); each words its own
reply from these facts.
"""

from __future__ import annotations

from dataclasses import dataclass

from .robot_model import RobotModel

# A load equal to the rating is within it, whatever the rounding of the sum of masses.
_TOLERANCE_KG = 1e-9


@dataclass(frozen=True)
class PayloadExcess:
    """An object (``payload_kg``) that with the tool (``tool_kg``) is over the arm's ``rated_kg`` (kg)."""

    payload_kg: float
    tool_kg: float
    rated_kg: float

    @property
    def total_kg(self) -> float:
        """The load at the flange: object plus tool."""
        return self.payload_kg + self.tool_kg

    @property
    def excess_kg(self) -> float:
        return self.total_kg - self.rated_kg


def payload_excess(robot: RobotModel, payload_kg: float) -> PayloadExcess | None:
    """The facts of ``payload_kg`` (kg, the carried object) being over ``robot``'s rating with its
    tool, or None when it is within it."""
    over = PayloadExcess(float(payload_kg), robot.tool.mass, robot.rated_payload_kg)
    return over if over.total_kg > over.rated_kg + _TOLERANCE_KG else None
