"""docs/ARCHITECTURE.md names only what exists: every module path in its table and every symbol in
its "exported" column and its data-flow drawing is a real module and a real attribute of it, and
its drawing of the layers is the import contract's."""

from __future__ import annotations

import importlib
import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "docs" / "ARCHITECTURE.md").read_text()


def _rows():
    for line in DOC.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3 and cells[0].startswith("`") and not set(cells[0]) <= set("-` "):
            yield cells


def _modules(cell: str) -> list[str]:
    return [m for m in re.findall(r"`([\w/]+(?:\.py)?/?)`", cell)]


def _as_module(path: str) -> str:
    return path.rstrip("/").removesuffix(".py").replace("/", ".")


def test_every_module_named_exists():
    missing = []
    for mod_cell, _, _ in _rows():
        for m in _modules(mod_cell):
            if not (ROOT / m).exists():
                missing.append(m)
    assert not missing, f"ARCHITECTURE.md names modules that do not exist: {missing}"


def test_every_exported_symbol_exists_in_its_modules():
    missing = []
    for mod_cell, _, exported in _rows():
        modules = [importlib.import_module(_as_module(m)) for m in _modules(mod_cell)
                   if m.endswith(".py") or (ROOT / m / "__init__.py").exists()]
        for sym in re.findall(r"`(\w+)`", exported):
            if modules and not any(hasattr(mod, sym) for mod in modules):
                missing.append(f"{sym} ({', '.join(mod.__name__ for mod in modules)})")
    assert not missing, f"ARCHITECTURE.md exports what its modules do not define: {missing}"


def _drawings() -> list[str]:
    return DOC.split("```")[1::2]


def test_the_layers_drawn_are_the_import_contract():
    """The drawing of the layers, top to bottom, is the contract's list (pyproject.toml)."""
    contract = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c["layers"] for c in contract if c["type"] == "layers")
    drawing = next(d for d in _drawings() if "core" in d and "PlanResult" not in d)
    drawn = [ln.split()[0] for ln in drawing.splitlines() if ln.strip() and ln.split()[0].replace("_", "").isalpha()]
    assert drawn == layers, (drawn, layers)
    assert all((ROOT / name / "__init__.py").is_file() for name in drawn)


def test_the_data_flow_names_real_stage_results():
    drawing = next(d for d in _drawings() if "PlanResult" in d)
    names = set(re.findall(r"\b([A-Z][A-Za-z]+)\b", drawing))
    import planner.goals
    import planner.parameterization
    import planner.path_planning
    import planner.pipeline
    import planner.setpoints
    import planner.verification

    homes = (planner.goals, planner.path_planning, planner.parameterization, planner.setpoints,
             planner.verification, planner.pipeline)
    missing = sorted(n for n in names if not any(hasattr(m, n) for m in homes))
    assert not missing, f"the drawing names stage results that do not exist: {missing}"
