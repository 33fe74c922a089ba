"""adl-motion planner: robot model, kinematics, IK, dynamics, collision, planning pipeline.

The Python API (docs/API.md): ``from planner import Planner``; ``Planner().plan(request)`` returns a
``planner.pipeline.PlanResult``. Errors are ``AdlMotionError`` subclasses with a stable ``code``.
"""

from .api import HOME, Planner, scene_label
from .errors import AdlMotionError, Infeasible, InvalidInput, SceneError
from .poses import Pose

__all__ = ["Planner", "HOME", "scene_label", "Pose", "AdlMotionError", "InvalidInput", "SceneError", "Infeasible"]
