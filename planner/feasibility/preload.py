"""Imported once by the local pool's fork server, before it forks any worker (``runner.FeasibilityPool``).

Importing this module loads the planning stack (OMPL, python-fcl, pinocchio, numba) and the
compiled kernels from numba's disk cache, so every pool worker forked from the server starts with
them in memory: 1.6 s of imports and 0.3 s of kernel loading per worker are paid once per pool
instead of once per worker. The fork server runs no thread (unlike the CLI, which may run zenoh or
Dask), so forking it is safe.
"""

from ..api import Planner  # noqa: F401 - the import is the point
from ..kernels import warm

warm()
