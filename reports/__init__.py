"""adl-motion reports: offline analyses and their figures, built on the planner (docs/ARCHITECTURE.md).

- ``workspace.py``: reachability and dexterity maps, ADL extents, torques, door passage (docs/WORKSPACE.md);
- ``mounts.py``: the mount-position sweep, ranked by feasible ADLs and stow width;
- ``paper_comparison.py``: the seed's six ADLs against the paper (docs/PAPER_COMPARISON.md).

matplotlib and the HTML live here, not in ``planner/``: the planning core draws nothing.
"""
