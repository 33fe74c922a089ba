"""adl-motion planner: robot model, kinematics, IK, dynamics, collision, planning pipeline.

The Python API (docs/API.md): ``from planner import Planner``; ``Planner().plan(request)`` returns a
``planner.pipeline.PlanResult``. Errors are ``AdlMotionError`` subclasses with a stable ``code``.
"""

from .errors import AdlMotionError, Infeasible, InvalidInput, SceneError
from .poses import Pose

# ``Planner`` pulls in pinocchio, FCL and OMPL (about a second); it is resolved on first access
# (PEP 562) so that light modules (``planner.errors``, ``planner.poses``, the scene loader, the
# CLI's --help) stay light. ``planner.api`` imports nothing from here, so this is no cycle.
_FROM_API = ("Planner", "HOME", "scene_label")


def __getattr__(name: str):
    if name in _FROM_API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")


__all__ = ["Planner", "HOME", "scene_label", "Pose", "AdlMotionError", "InvalidInput", "SceneError", "Infeasible"]
