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


def test_earlier_caches_in_the_package_are_pruned_and_shared_bases_left_alone(tmp_path):
    pkg = tmp_path / "pkg"
    base = pkg / "__pycache__"
    current = base / (K.CACHE_PREFIX + "0" * 16)
    old = [base / (K.CACHE_PREFIX + c * 16) for c in "ab"]
    other = base / "not-ours"
    for d in [current, *old, other]:
        (d / "x").mkdir(parents=True)
    removed = K.prune_stale_caches(str(current), str(pkg))
    assert sorted(removed) == sorted(map(str, old))
    assert current.is_dir() and other.is_dir() and not any(d.exists() for d in old)
    # a shared base (NUMBA_CACHE_DIR or the XDG cache) may hold other installed versions' caches
    shared = tmp_path / "xdg" / "adl-motion" / "numba"
    mine, theirs = shared / (K.CACHE_PREFIX + "1" * 16), shared / (K.CACHE_PREFIX + "2" * 16)
    for d in (mine, theirs):
        d.mkdir(parents=True)
    assert K.prune_stale_caches(str(mine), str(pkg)) == [] and theirs.is_dir()
