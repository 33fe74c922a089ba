"""docs/API.md is the contract: every key the request schemas accept is documented there, in the
section of the document it belongs to (found by walking the pydantic models, nested ones too)."""

from __future__ import annotations

import json
import re
import typing
from pathlib import Path

from pydantic import BaseModel

from core import requests as R
from service import protocol as P

API = Path(__file__).resolve().parents[1] / "docs" / "API.md"
ROOTS = (R.PlanRequest, R.FeasibilityRequest, P.ExecuteRequest, P.StopRequest, P.StatusRequest)


def _models_in(tp) -> set[type[BaseModel]]:
    """Every pydantic model inside an annotation (Annotated, unions, lists, dicts)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return {tp}
    out: set[type[BaseModel]] = set()
    for arg in typing.get_args(tp):
        out |= _models_in(arg)
    return out


def _walk() -> set[type[BaseModel]]:
    seen: set[type[BaseModel]] = set()
    todo = list(ROOTS)
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        for f in m.model_fields.values():
            todo.extend(_models_in(f.annotation))
    return seen


def _sections(text: str) -> dict[str, str]:
    """Model name -> the text of every section whose heading names it in backticks."""
    lines = text.splitlines()
    heads = [(i, len(ln) - len(ln.lstrip("#"))) for i, ln in enumerate(lines) if ln.startswith("#")]
    out: dict[str, str] = {}
    for k, (i, level) in enumerate(heads):
        end = next((j for j, lv in heads[k + 1:] if lv <= level), len(lines))
        for name in re.findall(r"`(\w+)`", lines[i]):
            out[name] = out.get(name, "") + "\n".join(lines[i:end])
    return out


def test_the_walk_reaches_the_nested_documents():
    names = {m.__name__ for m in _walk()}
    assert {"PlanRequest", "PoseDoc", "SceneDocument", "BodyDoc", "ScenePoseDoc", "TargetDoc", "ShapeDoc",
            "FeasibilityGoalDoc", "MountDoc", "ExecuteRequest"} <= names, names


def test_every_request_key_is_documented_in_its_section():
    sections = _sections(API.read_text())
    missing = []
    for m in sorted(_walk(), key=lambda c: c.__name__):
        # a key inherited from a documented base may be documented in that base's section
        owners = [c.__name__ for c in m.__mro__ if isinstance(c, type) and issubclass(c, BaseModel) and c.__name__ in sections]
        assert owners, f"docs/API.md has no section naming `{m.__name__}` in its heading"
        text = "\n".join(sections[o] for o in owners)
        for key in m.model_fields:
            if f"`{key}`" not in text:
                missing.append(f"{m.__name__}.{key}")
    assert not missing, f"keys the schemas accept but docs/API.md does not document: {missing}"


def test_the_docs_name_no_files_outside_the_project():
    text = API.read_text()
    # (no file of the project points outside it: tests/test_self_contained.py)
    for ref in set(re.findall(r"docs/[A-Z_]+\.md", text)):
        assert (API.parent.parent / ref).is_file(), ref


def test_the_five_line_example_runs_as_written(capsys, tmp_path, monkeypatch):
    code = re.search(r"```python\n(.*?)```", API.read_text(), re.S).group(1)
    assert len([ln for ln in code.splitlines() if ln.strip()]) == 5
    out = tmp_path / "table_pick.json"
    code = code.replace('"/tmp/table_pick.json"', repr(str(out)))  # the example's path, in this test's folder
    scope: dict = {}
    exec(compile(code, "docs/API.md", "exec"), scope)
    printed = capsys.readouterr().out
    assert scope["result"].ok and printed.startswith("<PlanResult ") and len(printed.splitlines()) == 1
    doc = json.loads(out.read_text())
    assert set(doc) >= {"t", "q", "qd", "qdd", "tau", "dt", "scene", "goal"}
