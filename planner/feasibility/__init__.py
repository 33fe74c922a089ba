"""Batch feasibility: goal sets -> one verdict, reason code and cause per goal (docs/FEASIBILITY.md).

- ``goalset.py``: goal-set files and documents -> jobs (grids, body-size and mount variants);
- ``judge.py``: one job's verdict (``plan`` mode: the full pipeline; ``reach`` mode: IK + collision
  + static torque at the goal);
- ``runner.py``: a batch in this process or a local process pool, the resume journal, the reply;
- ``preload.py``: what the local pool's fork server imports once for all its workers;
- ``dask_runner.py``: the same batch on a Dask cluster (imported only when asked for);
- ``report.py``: CSV and the table.
"""

from .goalset import MODES, GoalSet, Job, default_goal_document, load_goal_set, variant_scene_file
from .judge import evaluate, explain
from .report import CSV_COLUMNS, to_csv
from .runner import FeasibilityPool, Journal, run_feasibility, summarize

__all__ = ["FeasibilityPool", "Job", "GoalSet", "load_goal_set", "default_goal_document", "evaluate", "explain", "run_feasibility",
           "summarize", "to_csv", "Journal", "variant_scene_file", "MODES", "CSV_COLUMNS"]
