"""The numba cache directory (planner/kernels/__init__.py) is keyed by a digest of every kernel
source, so a change to any one kernel file (a callee another file's kernel inlines included)
never loads a stale compiled copy."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import planner.kernels as K

SOURCES = Path(K.__file__).parent


def _copy(tmp_path: Path) -> Path:
    pkg = tmp_path / "kernels"
    pkg.mkdir()
    for p in SOURCES.glob("*.py"):
        shutil.copy(p, pkg / p.name)
    return pkg


def test_a_changed_source_gives_another_cache_directory(tmp_path):
    pkg = _copy(tmp_path)
    before = K.sources_digest(str(pkg))
    assert before == K.sources_digest(str(SOURCES))  # names and bytes only, not where they are
    with open(pkg / "distances.py", "a") as f:  # a callee's file only
        f.write("\n# changed\n")
    after = K.sources_digest(str(pkg))
    assert after != before
    for env, writable in (({}, True), ({}, False), ({"NUMBA_CACHE_DIR": str(tmp_path / "mine")}, True)):
        a = K.cache_dir_for(before, env, str(pkg), writable)
        b = K.cache_dir_for(after, env, str(pkg), writable)
        assert a != b and os.path.dirname(a) == os.path.dirname(b)


def test_the_cache_directory_s_base(tmp_path):
    pkg, digest = str(tmp_path), "0123456789abcdef"
    name = K.CACHE_PREFIX + digest
    assert K.cache_dir_for(digest, {}, pkg, True) == os.path.join(pkg, "__pycache__", name)
    xdg = {"XDG_CACHE_HOME": "/x"}
    assert K.cache_dir_for(digest, xdg, pkg, False) == os.path.join("/x", "adl-motion", "numba", name)
    user = {"NUMBA_CACHE_DIR": "/u"}
    assert K.cache_dir_for(digest, user, pkg, True) == os.path.join("/u", name)
    # a child process inherits the parent's choice: the same directory, not one nested in it
    inherited = {"NUMBA_CACHE_DIR": os.path.join("/u", K.CACHE_PREFIX + "fedcba9876543210")}
    assert K.cache_dir_for(digest, inherited, pkg, True) == os.path.join("/u", name)
    chosen = {"NUMBA_CACHE_DIR": os.environ["NUMBA_CACHE_DIR"]}  # this process's own choice
    assert K.cache_dir_for(K.sources_digest(str(SOURCES)), chosen, str(SOURCES), True) == chosen["NUMBA_CACHE_DIR"]
