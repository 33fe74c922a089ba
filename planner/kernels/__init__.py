"""Compiled (numba) kernels for the planner's inner loops.

Each kernel module here has a pure-Python/numpy or library reference (pinocchio, python-fcl,
toppra) that stays selectable and is the oracle in the tests; the kernels give the reference's
result, faster.

JIT cost must not reach users, so every kernel is compiled with ``cache=True``. numba writes its
cache beside the sources (``__pycache__``); where the package directory is not writable (an
installed, read-only site-packages) the project chooses ``$XDG_CACHE_HOME/adl-motion/numba``
(``~/.cache/adl-motion/numba``), unless ``NUMBA_CACHE_DIR`` is already set. ``make`` warms the
cache once after installing (``python -m planner.kernels``), so a fresh process loads compiled
code instead of compiling it.
"""
from __future__ import annotations

import os


def _choose_cache_dir() -> None:
    # Must run before numba is imported: numba reads NUMBA_CACHE_DIR once, at import.
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    if os.access(os.path.dirname(os.path.abspath(__file__)), os.W_OK):
        return
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(base, "adl-motion", "numba")


_choose_cache_dir()


def warm() -> dict[str, float]:
    """Compile, or load from the disk cache, every kernel module's kernels.

    A kernel module takes part by defining ``warm()``, which calls each of its kernels once on
    small inputs of the types the planner uses. Returns the seconds each module took.
    """
    import importlib
    import pkgutil
    import time

    seconds: dict[str, float] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        t0 = time.perf_counter()
        module = importlib.import_module(f"{__name__}.{info.name}")
        warm_module = getattr(module, "warm", None)
        if warm_module is not None:
            warm_module()
        seconds[info.name] = time.perf_counter() - t0
    return seconds
