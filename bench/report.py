"""docs/BENCHMARKS.md from bench/results/*.json: the numbers of the last `make bench`, with date and machine."""

from __future__ import annotations

import json
from pathlib import Path

from bench.common import RESULTS, machine

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "BENCHMARKS.md"

INTRO = """# Benchmarks

Produced by `make bench` (this file is rewritten from `bench/results/*.json`; do not edit the
numbers by hand). The machine is a shared 2-core VM: absolute times are noisy, ratios measured in
one run are the meaningful comparisons. Targets come from the issues; a missed target is shown as
measured, never hidden.
"""


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
    if isinstance(v, (list, tuple)) and len(v) <= 8 and all(isinstance(x, (int, float)) for x in v):
        return "[" + ", ".join(_fmt(float(x)) for x in v) + "]"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return str(v)


def _section(doc: dict) -> list[str]:
    name = doc.get("name", "?")
    out = [f"## {name}", "", f"Run {doc.get('date', '?')} on {doc.get('machine', {}).get('cpu', '?')} "
           f"({doc.get('machine', {}).get('cores', '?')} cores, {doc.get('machine', {}).get('memory', '')}).", ""]
    if "summary_md" in doc:
        out += [doc["summary_md"], ""]
        return out
    out += ["| metric | value |", "| --- | --- |"]
    for k, v in doc.items():
        if k in ("name", "date", "machine") or isinstance(v, list) and len(v) > 8:
            continue
        if isinstance(v, dict) and any(isinstance(x, (dict, list)) for x in v.values()):
            for k2, v2 in v.items():
                out.append(f"| {k}.{k2} | {_fmt(v2)} |")
            continue
        out.append(f"| {k} | {_fmt(v)} |")
    return out + [""]


def write_report() -> Path:
    lines = [INTRO]
    m = machine()
    lines += [f"Machine of the last report: {m['cpu']}, {m['cores']} cores, {m['memory']}, Python {m['python']}.", ""]
    for p in sorted(RESULTS.glob("*.json")):
        try:
            lines += _section(json.loads(p.read_text()))
        except (ValueError, OSError):
            continue
    DOC.parent.mkdir(exist_ok=True)
    DOC.write_text("\n".join(lines))
    return DOC


if __name__ == "__main__":
    print(write_report())
