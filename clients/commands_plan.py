"""CLI commands for planning: plan, adls."""

from __future__ import annotations

import json
from pathlib import Path

from core.errors import InvalidInput

from .cli import angles, command, esc


def plan_request_from_args(args) -> dict:
    """The plan request (docs/PROTOCOL.md) that the flags describe: the same document the service takes."""
    from planner.api import request_from_flags

    given = [k for k in ("adl", "goal_joints", "goal_position") if getattr(args, k) is not None]
    if len(given) != 1:
        raise InvalidInput("give exactly one goal: --adl ID, --goal-joints J1..J6 or --goal-position X Y Z", code="invalid_arguments")
    pose = args.goal_position is not None
    return request_from_flags(
        adl=args.adl, goal_joints=angles(args.goal_joints, args.deg), start_joints=angles(args.start_joints, args.deg),
        goal_position=([v / 1000.0 for v in args.goal_position] if args.mm else list(args.goal_position)) if pose else None,
        goal_rpy=angles(args.goal_rpy, args.deg) if pose else None, goal_quaternion=args.goal_quaternion if pose else None,
        frame=args.frame if pose else None,
        **{k: getattr(args, k) for k in ("payload_kg", "scene", "seed", "planner", "time_budget_s")})


def _inline_scene(scene: str) -> dict:
    """A local scene file as the document a service takes (a service opens no file a client names)."""
    from collision_models.document import export_document
    from collision_models.loader import load_scene_spec, objects_table

    return export_document(load_scene_spec(scene), "base", objects_table())


def _plan(args) -> dict:
    req = plan_request_from_args(args)
    if args.service:
        from collision_models.loader import is_scene_path

        from .client import Client, ServiceError

        if isinstance(req.get("scene"), str) and is_scene_path(req["scene"]):
            req["scene"] = _inline_scene(req["scene"])

        with Client(connect=args.service) as c:
            try:
                doc = c.plan(req)
            except ServiceError as e:  # infeasible plans and bad requests come back as structured errors
                return e.to_dict()
            if args.out and doc.get("ok"):
                Path(args.out).write_text(json.dumps(c.fetch(doc["plan_id"])))
                doc["out"] = str(args.out)
            return doc
    from planner.api import Planner

    res = Planner().plan(req)
    doc = res.to_dict()
    if args.out and res.ok:
        doc["out"] = str(res.save(args.out))
    return doc


def _peak(torques) -> str:
    j = max(range(len(torques)), key=lambda i: abs(torques[i]))
    return f"J{j + 1} {abs(torques[j]):.1f}"


def render_plan(doc: dict, console) -> None:
    from rich.table import Table

    clear = doc["min_clearance_m"]
    console.print(f"[bold green]plan {doc['plan_id']}[/]: {doc['duration_s']:.2f} s, {doc['n_setpoints']} setpoints "
                  f"at 250 Hz, energy {doc['energy_j']:.1f} J")
    console.print(f"min clearance {'-' if clear is None else f'{clear * 1000:.0f} mm'}, goal error "
                  f"{(doc['goal_error_m'] or 0) * 1000:.2f} mm, peak torque {_peak(doc['peak_torque_nm'])} N·m")
    t = Table(title="segments")
    t.add_column("segment", ratio=1, min_width=16)  # the only column that wraps: the numbers never do
    t.add_column("kind", no_wrap=True)
    for c in ("time\n[s]", "load\n[kg]", "peak\n[N·m]", "clear.\n[mm]", "TCP\n[mm/s]"):
        t.add_column(esc(c), justify="right", no_wrap=True)
    for sg in doc["segments"]:
        c = sg["min_clearance_m"]
        t.add_row(sg["label"], sg["kind"], f"{sg['duration_s']:.2f}", f"{sg['payload_kg']:g}", _peak(sg["peak_torque_nm"]),
                  "-" if c is None else f"{c * 1000:.0f}", f"{sg['max_tcp_speed_mps'] * 1000:.0f}")
    console.print(t)
    stages = dict(doc["timing_ms"])
    total = stages.pop("total", None)  # on a line of its own: the stages' line then fits 80 columns
    console.print(esc("planning time [ms]: ") + ("" if total is None else f"{total:.0f} in all; ") + "by stage:")
    console.print("  " + ", ".join(f"{k} {v:.0f}" for k, v in stages.items()))
    if doc.get("out"):
        console.print(f"[bold green]wrote[/] the trajectory file to {doc['out']}")


def _adls(args) -> dict:
    from planner.adl_catalog import catalog_document

    return catalog_document()


def render_adls(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title="ADL catalog (seed Table 1)")
    for c in ("no.", "id", "title", "paper verdict", "scene", "segments"):
        t.add_column(esc(c))
    for a in doc["adls"]:
        t.add_row(str(a["table1_no"]), a["id"], a["title"], a["paper_verdict"], a["scene"], str(len(a["segments"])))
    console.print(t)


def _paper_comparison(args) -> dict:
    from reports.paper_comparison import compare, write_markdown

    rows = compare(seed=args.seed)
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_markdown(rows, out)
    except OSError as e:
        raise InvalidInput(f"cannot write {args.out}: {e.strerror}", field="out", fix="choose a writable --out path") from None
    return {"ok": True, "out": args.out, "adls": [r.__dict__ for r in rows]}


def render_paper_comparison(doc: dict, console) -> None:
    from rich.table import Table

    t = Table(title="the paper's six ADLs: TCP extents, ours and the paper's (taught by hand)")
    for c in ("ADL", "ours X/Y/Z [cm]", "paper X/Y/Z [cm]", "peak [N·m]", "energy [J]"):
        t.add_column(esc(c), justify="left" if c == "ADL" else "right", no_wrap=c == "ADL")

    def xyz(v) -> str:
        return "/".join(f"{x:.0f}" for x in v)

    for r in doc["adls"]:
        if not r["ok"]:
            t.add_row(r["id"], f"[red]{esc(r['reason'])}[/]", xyz(r["paper_cm"]), "-", "-")
            continue
        tau = r["peak_torque_nm"]
        j = max(range(6), key=lambda i: tau[i])
        t.add_row(r["id"], xyz(r["extents_cm"]), xyz(r["paper_cm"]), f"J{j + 1} {tau[j]:.1f}", f"{r['energy_j']:.1f}")
    console.print(t)
    console.print(f"[bold green]wrote[/] {esc(doc['out'])} (the comparison and why the figures differ)")


def register(sub, common) -> None:
    p = command(sub, common, "plan", "Plan a verified 250 Hz trajectory to an ADL, a pose or a joint goal.", _plan, render_plan)
    p.add_argument("--adl", help="ADL id (see `adl-motion adls`)")
    p.add_argument("--goal-joints", nargs=6, type=float, metavar="J")
    p.add_argument("--goal-position", nargs=3, type=float, metavar=("X", "Y", "Z"), help="TCP position (m, mm with --mm)")
    p.add_argument("--goal-rpy", nargs=3, type=float, metavar=("R", "P", "Y"), help="TCP orientation (default: tool pointing down)")
    p.add_argument("--goal-quaternion", nargs=4, type=float, metavar=("W", "X", "Y", "Z"))
    p.add_argument("--frame", choices=("base", "wheelchair"), default="base", help="frame of --goal-position")
    p.add_argument("--start-joints", nargs=6, type=float, metavar="J", help="start configuration (default: the home pose)")
    p.add_argument("--payload-kg", type=float)
    p.add_argument("--scene", help="scene name or path to a scene file (.json export format or .yaml); with "
                   "--service a file is sent as the scene document itself")
    p.add_argument("--seed", type=int)
    p.add_argument("--planner", help="RRTConnect (default), RRTstar, BITstar, PRM, AORRTC, ...")
    p.add_argument("--time-budget-s", type=float)
    p.add_argument("--deg", action="store_true")
    p.add_argument("--mm", action="store_true")
    p.add_argument("--out", help="write the trajectory file (docs/PROTOCOL.md) here")
    p.add_argument("--service", "--connect", dest="service", metavar="ENDPOINT",
                   help="plan through a running service, e.g. tcp/127.0.0.1:7447")

    command(sub, common, "adls", "List the eleven ADLs of the seed's Table 1.", _adls, render_adls)

    p = command(sub, common, "paper-comparison", "Plan the paper's six ADLs and compare extents, torques, energy.", _paper_comparison,
                render_paper_comparison)
    p.add_argument("--out", default="paper-comparison/PAPER_COMPARISON.md",
                   help="Markdown file to write (default paper-comparison/PAPER_COMPARISON.md)")
    p.add_argument("--seed", type=int, default=1)


__all__ = ["register", "plan_request_from_args"]
