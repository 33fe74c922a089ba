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


def _defer_pyplot() -> None:
    """Stand in for ``matplotlib.pyplot`` until something uses it (start-up time, issue 13).

    toppra imports pyplot at module level (``toppra.algorithm``), only for its plotting helpers,
    which the planner never calls; pyplot's import alone is a third of a second of every fresh
    process (``adl-motion plan``, a new worker). The stand-in imports the real pyplot on the first
    attribute anyone reads (``plt.subplots``; ``matplotlib.use`` reads ``switch_backend``) and
    hands that attribute over, so the figure code of ``reports/`` and ``clients/`` is unchanged.
    """
    import importlib
    import sys
    import types

    name = "matplotlib.pyplot"
    if name in sys.modules:
        return
    stub = types.ModuleType(name, "matplotlib.pyplot, imported on first use (planner/__init__.py)")

    def __getattr__(attr: str):
        if sys.modules.get(name) is stub:
            del sys.modules[name]
        return getattr(importlib.import_module(name), attr)

    stub.__getattr__ = __getattr__
    sys.modules[name] = stub


_defer_pyplot()
