"""The import contracts (pyproject.toml, [tool.importlinter]) hold: imports run clients > service >
reports > planner > collision_models > core, neither the product nor bench/harness imports the
tests, and the planning core and the service load no matplotlib, function-level imports included
(import-linter reads every import)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_imports_never_run_up_the_layers():
    lint = Path(sys.executable).with_name("lint-imports")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "4 kept, 0 broken" in r.stdout, r.stdout[-2000:]
