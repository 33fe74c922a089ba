"""CSV output of a feasibility reply (the table is the CLI's: clients/commands_analysis.py)."""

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


