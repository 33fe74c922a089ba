"""CLI commands for batch analysis: feasibility, workspace, mounts (docs/FEASIBILITY.md, docs/WORKSPACE.md)."""

from __future__ import annotations

import json
from pathlib import Path

from core.errors import InvalidInput

from .cli import command, esc


def _positive(name: str, v) -> int:
    if v is None:
        return v
    if v < 1:
        raise InvalidInput(f"--{name} must be >= 1, got {v}", code="invalid_arguments", field=name)
    return v


def _writable(path: str, what: str) -> Path:
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InvalidInput(f"cannot create the directory of {what} {path!r}: {e.strerror}; choose a writable path",
                           field=what) from None
    return p


def _progress(args) -> bool:
    """Progress on stderr: a live bar on a terminal, a line per step with elapsed time otherwise."""
    return not args.no_progress


def _feasibility(args) -> dict:
    from planner.feasibility import run_feasibility, to_csv

    _positive("workers", args.workers)
    csv_path = _writable(args.csv, "csv") if args.csv else None
    out_path = _writable(args.out, "out") if args.out else None
    journal = str(_writable(args.journal, "journal")) if args.journal else None
    doc = run_feasibility(args.goals, workers=args.workers, seed=args.seed, mode=args.mode, journal=journal,
                          progress=_progress(args), dask=args.dask)
    if csv_path:
        csv_path.write_text(to_csv(doc))
        doc["summary"]["csv"] = str(csv_path)
    if out_path:
        out_path.write_text(json.dumps(doc, allow_nan=False))
        doc["summary"]["out"] = str(out_path)
    return doc


def _render_feasibility(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title=esc(f"feasibility: {doc['summary'].get('name', '')}"))
    for c in ("goal", "verdict", "reason", "paper"):
        t.add_column(esc(c), overflow="fold")
    for r in doc["results"]:
        verdict = "[green]feasible[/]" if r["feasible"] else "[red]infeasible[/]"
        paper = r.get("paper_verdict") or ""
        if paper and r.get("agrees_with_paper") is False:
            paper += " [yellow](differs)[/]"
        elif paper and r.get("agrees_with_paper") is None:  # a payload, user or mount of its own
            paper = f"[dim]{paper} (other conditions)[/]"
        goal = r["id"] + (f" ({r['variant']})" if r.get("variant") else "") + (" *" if r.get("caveat") else "")
        t.add_row(esc(goal), verdict, esc(r["reason"]), paper)
    console.print(t)
    s = doc["summary"]
    reasons = ", ".join(f"{k} {v}" for k, v in s["by_reason"].items())
    console.print(esc(f"{s['feasible']}/{s['n']} feasible ({reasons})"))
    if any(r.get("caveat") for r in doc["results"]):
        console.print("* planned with a caveat (kinematics only): --json gives it")
    if "adl" in s:
        a = s["adl"]
        n = a["compared_with_paper"]
        console.print(f"agrees with the paper on {a['agree_with_paper']}/{n} ADLs"
                      + (f" (under the paper's conditions; {a['n'] - n} with a payload, user or mount of their own)"
                         if n < a["n"] else ""))
    console.print(f"{s['computed']} computed, {s['resumed']} from the journal, {s['elapsed_s']:.1f} s; "
                  "each infeasible goal's detail: --json or --csv FILE")
    fo = s.get("fanout")
    if fo:
        by = ", ".join(f"{k} {v}" for k, v in fo.get("answered_by", {}).items())
        line = f"answered by {by}; {fo.get('retried', 0)} retried"
        for k in ("dead", "joined_late", "unreachable"):
            if fo.get(k):
                line += f"; {k.replace('_', ' ')} {', '.join(map(str, fo[k]))}"
        console.print(esc(line))
    for f in ("csv", "out"):
        if s.get(f):
            console.print(f"[bold green]wrote[/] {esc(s[f])}")


def _workspace(args) -> dict:
    from reports.workspace import WorkspaceOptions, workspace_report

    for n in ("samples", "orientations"):
        _positive(n, getattr(args, n))
    if args.voxel is not None and not (0.02 <= args.voxel <= 0.5):
        raise InvalidInput(f"--voxel must be within [0.02, 0.5] m, got {args.voxel}", code="invalid_arguments", field="voxel")
    opts = WorkspaceOptions(
        samples=args.samples or WorkspaceOptions.samples,
        voxel_m=args.voxel or WorkspaceOptions.voxel_m,
        orientations=args.orientations or WorkspaceOptions.orientations,
        seed=args.seed if args.seed is not None else 1,
        adls=tuple(args.adls) if args.adls else None,
        stow_samples=args.stow_samples or WorkspaceOptions.stow_samples,
        scene=args.scene or "default",
    )
    out = _writable(str(Path(args.out) / "x"), "out").parent
    return workspace_report(out, opts, progress=_progress(args))


def _render_workspace(doc: dict, console) -> None:
    console.print(f"[bold green]wrote[/] the workspace report {esc(str(doc['report']))}")
    for f in doc["figures"]:
        console.print(f"  {esc(str(f))}")
    d = doc["door"]
    fit = "fits" if d["fits"] else f"protrudes by {-d['margin_m'] * 1000:.0f} mm"
    console.print(f"door passage: {d['total_width_m'] * 1000:.0f} mm wide in the best stow pose, "
                  f"{d['door_clear_m'] * 1000:.0f} mm door: {fit}")
    c = doc["combined"]
    console.print("combined ADL extents X/Y/Z: " + " / ".join(f"{v:.0f}" for v in c["extent_cm"]) + " cm (the paper's "
                  + " / ".join(f"{v:.0f}" for v in c["paper_cm"]) + " cm)")


def _mounts(args) -> dict:
    from reports.mounts import MountOptions, mount_sweep

    _positive("workers", args.workers)
    opts = MountOptions(
        xs=tuple(args.x) if args.x else MountOptions.xs,
        ys=tuple(args.y) if args.y else MountOptions.ys,
        zs=tuple(args.z) if args.z else MountOptions.zs,
        mode=args.mode or "plan",
        seed=args.seed if args.seed is not None else 1,
        adls=tuple(args.adls) if args.adls else None,
        stow_samples=args.stow_samples or MountOptions.stow_samples,
    )
    out = _writable(str(Path(args.out) / "x"), "out").parent
    return mount_sweep(out, opts, workers=args.workers, progress=_progress(args), journal=args.journal)


def _render_mounts(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title="mount positions (xArm base, wheelchair frame), best first")
    for c in ("rank", "x, y, z [mm]", "ADLs", "stow width [mm]", "door margin [mm]"):
        t.add_column(esc(c), justify="right")
    for i, m in enumerate(doc["mounts"][:15]):
        t.add_row(str(i + 1), ", ".join(f"{v * 1000:.0f}" for v in m["position"]), f"{m['n_feasible']}/{m['n_adls']}",
                  f"{m['stow_width_m'] * 1000:.0f}" if m["stow_width_m"] is not None else "-",
                  f"{m['door_margin_m'] * 1000:+.0f}" if m["door_margin_m"] is not None else "-")
    console.print(t)
    for m in doc.get("invalid_mounts", []):
        console.print(f"[yellow]skipped[/] {esc(m['id'])}: {esc(m['error']['message'])}")
    b = doc["best"]
    console.print(f"best: {', '.join(f'{v * 1000:.0f}' for v in b['position'])} mm, {b['n_feasible']} ADLs feasible: "
                  f"{esc(', '.join(b.get('feasible', [])))}")
    console.print(f"[bold green]wrote[/] {esc(str(doc['figure']))}")


def register(sub, common) -> None:
    p = command(sub, common, "feasibility", "batch verdicts (feasible, reason, cause) for a goal set; default: the eleven Table 1 ADLs",
                _feasibility, _render_feasibility)
    p.add_argument("goals", nargs="?", metavar="GOALS.yaml", help="goal-set file (docs/FEASIBILITY.md); default: the Table 1 ADLs")
    p.add_argument("--workers", type=int, default=1, help="worker processes on this machine, for the local pool or --dask local (default 1)")
    p.add_argument("--seed", type=int, help="planning seed for every goal (overrides the file's; default 1)")
    p.add_argument("--mode", choices=("plan", "reach"), help="override every goal's mode: full planning or IK+collision+torque only")
    p.add_argument("--csv", metavar="FILE", help="also write the results as CSV")
    p.add_argument("--out", metavar="FILE", help="also write the JSON reply to FILE")
    p.add_argument("--journal", metavar="FILE", help="JSONL journal: finished goals are appended; a rerun skips them (resume)")
    p.add_argument("--dask", metavar="SCHEDULER",
                   help="run the goals on Dask: `local` (a cluster of --workers processes on this machine) or the address "
                        "of a running scheduler, tcp://HOST:8786 (docs/FEASIBILITY.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")

    p = command(sub, common, "workspace", "reachability maps, ADL paths and extents, torque plots, door passage (PNG + HTML + extents.json)",
                _workspace, _render_workspace)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.add_argument("--samples", type=int, help="joint-space samples for the reachable workspace (default 20000)")
    p.add_argument("--voxel", type=float, help="voxel edge in metres for the reachability map (default 0.1)")
    p.add_argument("--orientations", type=int, help="approach directions per voxel for the dexterity measure (default 14)")
    p.add_argument("--stow-samples", type=int, help="random configurations in the stow-pose search (default 20000)")
    p.add_argument("--adls", nargs="+", metavar="ID", help="ADLs to plan (default: all eleven)")
    p.add_argument("--scene", help="scene for the reachability map and stow search (default: default)")
    p.add_argument("--seed", type=int, help="sampling and planning seed (default 1)")
    p.add_argument("--no-progress", action="store_true")

    p = command(sub, common, "mounts", "sweep arm mount positions on the wheelchair; rank by Table 1 ADLs feasible and door width",
                _mounts, _render_mounts)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (mounts.json, mounts.png)")
    p.add_argument("--x", type=float, nargs="+", metavar="X", help="mount x positions (m, wheelchair frame)")
    p.add_argument("--y", type=float, nargs="+", metavar="Y", help="mount y positions (m; negative = right side)")
    p.add_argument("--z", type=float, nargs="+", metavar="Z", help="mount heights (m)")
    p.add_argument("--adls", nargs="+", metavar="ID", help="ADLs to judge (default: all eleven)")
    p.add_argument("--mode", choices=("plan", "reach"), help="plan (default) or reach (IK + collision + torque only)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seed", type=int)
    p.add_argument("--stow-samples", type=int, help="random configurations per mount in the stow search (default 4000)")
    p.add_argument("--journal", metavar="FILE", help="resume journal for the feasibility part")
    p.add_argument("--no-progress", action="store_true")
