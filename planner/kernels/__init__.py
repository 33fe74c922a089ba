"""Compiled (numba) kernels for the planner's inner loops.

Each kernel module here has a pure-Python/numpy or library reference (pinocchio, python-fcl,
toppra) that stays selectable and is the oracle in the tests; the kernels give the reference's
result, faster. IK (``ik.py``) has no second implementation: its oracle is the independent FK
(``tests/independent.py``), with a dense scan for the enumeration.

JIT cost must not reach users, so every kernel is compiled with ``cache=True``, into the directory
``_choose_cache_dir`` sets as ``NUMBA_CACHE_DIR`` before numba loads: one per digest of the kernel
sources (``kernels-<digest>``), under ``__pycache__`` beside the sources, or under
``$XDG_CACHE_HOME/adl-motion/numba`` (``~/.cache/adl-motion/numba``) where the package directory
is not writable (an installed, read-only site-packages), or under a ``NUMBA_CACHE_DIR`` the user
set. ``make`` warms the cache once after installing (``python -m planner.kernels``), so a fresh
process loads compiled code instead of compiling it; the warm-up also removes the caches of earlier
sources from the package's ``__pycache__`` (``prune_stale_caches``; a shared base is left alone).
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping

CACHE_PREFIX = "kernels-"  # a cache directory of this package: CACHE_PREFIX + the sources' digest


def sources_digest(package_dir: str) -> str:
    """The first 16 hex digits of the SHA-256 of every kernel source (``*.py``: names and bytes)."""
    h = hashlib.sha256()
    for name in sorted(n for n in os.listdir(package_dir) if n.endswith(".py")):
        h.update(name.encode() + b"\0")
        with open(os.path.join(package_dir, name), "rb") as f:
            h.update(f.read() + b"\0")
    return h.hexdigest()[:16]


def cache_dir_for(digest: str, environ: Mapping[str, str], package_dir: str, writable: bool) -> str:
    """The numba cache directory for kernel sources of ``digest``.

    The base is the user's ``NUMBA_CACHE_DIR`` if set (one this function chose, inherited by a
    child process, counts as its own base), else ``__pycache__`` beside the sources when
    ``writable``, else the XDG cache dir; the directory is ``kernels-<digest>`` in it.
    """
    user = environ.get("NUMBA_CACHE_DIR")
    if user:
        base = os.path.dirname(user) if os.path.basename(user).startswith(CACHE_PREFIX) else user
    elif writable:
        base = os.path.join(package_dir, "__pycache__")
    else:
        home = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = os.path.join(home, "adl-motion", "numba")
    return os.path.join(base, CACHE_PREFIX + digest)


def prune_stale_caches(current: str | None = None, package_dir: str | None = None) -> list[str]:
    """Remove the ``kernels-<digest>`` directories beside ``current`` (default: this process's
    ``NUMBA_CACHE_DIR``) when they live in the package's own (default: this package's)
    ``__pycache__`` (those were compiled from earlier versions of these very sources and are never read
    again); a shared base (``NUMBA_CACHE_DIR``, the XDG cache, which other installed versions may use)
    is left alone. Returns the directories removed."""
    import shutil

    current = current or os.environ["NUMBA_CACHE_DIR"]
    package_dir = package_dir or os.path.dirname(os.path.abspath(__file__))
    base = os.path.dirname(os.path.abspath(current))
    if base != os.path.join(os.path.abspath(package_dir), "__pycache__") or not os.path.isdir(base):
        return []
    removed = []
    for name in sorted(os.listdir(base)):
        path = os.path.join(base, name)
        if name.startswith(CACHE_PREFIX) and path != os.path.abspath(current) and os.path.isdir(path):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def _choose_cache_dir() -> None:
    """Set ``NUMBA_CACHE_DIR`` to a directory keyed by a digest of all kernel sources.

    numba's ``cache=True`` index is keyed by the defining file only: a kernel that calls an njit
    function of another file here (geometry's search calls distances' and frames' kernels) would
    load its stale compiled copy when only the callee's file changed. A directory per digest of
    every source makes any change to any kernel file start from an empty cache. Must run before
    numba is imported: numba reads ``NUMBA_CACHE_DIR`` once, at import.
    """
    package_dir = os.path.dirname(os.path.abspath(__file__))
    os.environ["NUMBA_CACHE_DIR"] = cache_dir_for(sources_digest(package_dir), os.environ, package_dir,
                                                  os.access(package_dir, os.W_OK))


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
