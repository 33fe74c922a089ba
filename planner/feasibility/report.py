"""CSV and table output of a feasibility reply."""

from __future__ import annotations

import csv
import io

CSV_COLUMNS = ("id", "kind", "mode", "feasible", "reason", "detail", "adl", "paper_verdict", "agrees_with_paper",
               "payload_kg", "user_size", "mount", "segment", "joint", "torque_nm", "limit_nm", "excess_nm", "bodies",
               "out_of_reach_m", "duration_s", "energy_j", "min_clearance_m", "peak_torque_nm", "ms")


def to_csv(doc: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    for r in doc["results"]:
        row = []
        for c in CSV_COLUMNS:
            v = r.get(c)
            if isinstance(v, list):
                v = ";".join("-".join(x) if isinstance(x, list) else (f"{x:.3f}" if isinstance(x, float) else str(x)) for x in v)
            row.append("" if v is None else v)
        w.writerow(row)
    return buf.getvalue()


def render_table(doc: dict, console) -> None:
    from rich.markup import escape
    from rich.table import Table

    t = Table(title=f"feasibility: {doc['summary'].get('name', '')}", show_lines=False)
    for c in ("goal", "verdict", "reason", "paper", "detail"):
        t.add_column(c, overflow="fold")
    for r in doc["results"]:
        verdict = "[green]feasible[/]" if r["feasible"] else "[red]infeasible[/]"
        paper = ""
        if r.get("paper_verdict"):
            paper = r["paper_verdict"] + (" [yellow](differs)[/]" if r.get("agrees_with_paper") is False else "")
        t.add_row(escape(r["id"]), verdict, r["reason"], paper, escape(str(r.get("detail", ""))[:220]))
    console.print(t)
    s = doc["summary"]
    line = f"{s['feasible']}/{s['n']} feasible; by reason {s['by_reason']}"
    if "adl" in s:
        line += f"; agrees with the paper on {s['adl']['agree_with_paper']}/{s['adl']['n']} ADLs"
    line += f"; {s['computed']} computed, {s['resumed']} from the journal, {s['elapsed_s']:.1f} s"
    console.print(line)
    engine = s.get("engine", "local")
    line = f"engine {engine}, {s['workers']} worker(s)"
    dk = s.get("dask")
    if dk:
        line += f" at {dk['scheduler']}; dashboard {dk['dashboard'] or 'none (bokeh is not installed)'}"
        if dk.get("resubmitted"):
            line += f"; {dk['resubmitted']} goal(s) resubmitted one by one after a worker died"
    console.print(escape(line))
