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


# -- imports inside functions (read from the source: the AST of every product module) ------------------
PRODUCT = ("core", "collision_models", "planner", "reports", "service", "clients")  # bottom to top


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PRODUCT:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _imports(mods: dict[str, Path]) -> list[tuple[str, str, bool, int]]:
    """(importer, imported product module, inside a function, line) for every import of the product."""
    import ast

    edges = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text())
        in_fn = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef)) for n in ast.walk(f)}
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package
                for _ in range(max(node.level - 1, 0)):
                    base = base.rpartition(".")[0]
                prefix = (base + ("." + node.module if node.module else "")) if node.level else node.module
                targets = [f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in mods else prefix for a in node.names]
            else:
                continue
            for t in targets:
                while t not in mods and "." in t:
                    t = t.rpartition(".")[0]
                if t in mods and t != name:
                    edges.append((name, t, id(node) in in_fn, node.lineno))
    return edges


def _cycles(nodes, succ) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in succ.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while not comp or comp[-1] != v:
                comp.append(stack.pop())
                on.discard(comp[-1])
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(nodes):
        if v not in index:
            visit(v)
    return out


def test_no_import_inside_a_function_runs_up_the_layers():
    edges = _imports(_modules())
    layer = {pkg: i for i, pkg in enumerate(PRODUCT)}
    up = [f"{a} -> {b} (line {ln})" for a, b, in_fn, ln in edges
          if in_fn and layer[b.partition(".")[0]] > layer[a.partition(".")[0]]]
    assert not up, up
    assert any(in_fn for _, _, in_fn, _ in edges)  # the walk sees them


def test_no_import_inside_a_function_hides_a_cycle():
    """Imports inside functions stay for what is loaded on first use (OMPL, the planner in the CLI's
    light commands, the streamer's process); none closes a cycle of modules, which an import at the
    top would make fail."""
    mods = _modules()
    succ: dict[str, set[str]] = {}
    for a, b, _in_fn, _ln in _imports(mods):
        succ.setdefault(a, set()).add(b)
    assert not _cycles(mods, succ)
    # the check finds one: planner.api importing the feasibility package, which stands on planner.api
    assert _cycles(mods, {**succ, "planner.api": succ.get("planner.api", set()) | {"planner.feasibility"}})


MAX_PLANNER_MODULE_LINES = 600  # issue 18: a planner module over this holds more than one concern


def test_no_planner_module_is_over_600_lines():
    sizes = {str(p.relative_to(ROOT)): len(p.read_text().splitlines()) for p in (ROOT / "planner").rglob("*.py")}
    assert any(p.startswith("planner/kernels/") for p in sizes)  # the walk reaches the kernels too
    over = {p: n for p, n in sizes.items() if n > MAX_PLANNER_MODULE_LINES}
    assert not over, f"split these by concern: {over}"
