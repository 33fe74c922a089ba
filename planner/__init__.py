"""adl-motion planner: robot model, kinematics, IK, dynamics, collision, planning pipeline.

The Python API (docs/API.md): ``from planner import Planner``; ``Planner().plan(request)`` returns a
``planner.pipeline.PlanResult``. Errors are ``core.errors.AdlMotionError`` subclasses with a stable ``code``.
"""

# ``Planner`` pulls in pinocchio, FCL and OMPL (about a second); the public names are resolved on
# first access (PEP 562) so that light modules (the scene loader, the CLI's --help) stay light. The
# modules named here import nothing from this package's __init__, so this is no cycle.
_PUBLIC = {
    "Planner": "api", "scene_label": "api",
    "PlanResult": "pipeline", "SegmentResult": "stages",  # a plan's result, per segment
    "SetpointStream": "setpoints",  # the 250 Hz setpoints
    "VerificationReport": "verification",
}


def __getattr__(name: str):
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")


__all__ = sorted(_PUBLIC)
