"""adl-motion planner: robot model, kinematics, IK, dynamics, collision, planning pipeline.

The Python API (docs/API.md): ``from planner import Planner``; ``Planner().plan(request)`` returns a
``planner.pipeline.PlanResult``. Errors are ``core.errors.AdlMotionError`` subclasses with a stable ``code``.
"""

# ``Planner`` pulls in pinocchio, FCL and OMPL (about a second); it is resolved on first access
# (PEP 562) so that light modules (the scene loader, the CLI's --help) stay light. ``planner.api`` imports nothing from here, so this is no cycle.
_FROM_API = ("Planner", "scene_label")


def __getattr__(name: str):
    if name in _FROM_API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")


__all__ = ["Planner", "scene_label"]
