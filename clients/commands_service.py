"""CLI: ``serve`` (the zenoh service) and ``sim-arm`` (the simulated xArm6 controller)."""

from __future__ import annotations

import argparse
from pathlib import Path

from clients.cli import command
from core.errors import InvalidInput


def _parse_joints(values):
    if values is None:
        return None
    import math

    from planner.robot_model import RobotModel

    try:
        q = [float(v) for v in values]
    except ValueError:
        raise InvalidInput(f"--q0 takes 6 numbers (rad), got {values}", code="invalid_arguments") from None
    lim = RobotModel.default().limits
    if not all(math.isfinite(v) for v in q) or not lim.within_position(q):
        raise InvalidInput(f"--q0 {q} must be finite and within the joint limits {list(zip(lim.lower, lim.upper))}",
                           code="invalid_arguments")
    return q


def _serve(args: argparse.Namespace) -> dict:
    from service.executor import ExecutorConfig
    from service.server import ServerOptions, serve

    import math

    if args.workers < 1 or args.queue < 0:
        raise InvalidInput("--workers must be >= 1 and --queue >= 0", code="invalid_arguments")
    if not (math.isfinite(args.heartbeat_ms) and 4.0 <= args.heartbeat_ms <= 10_000):
        raise InvalidInput("--heartbeat-ms must be a number of milliseconds in [4, 10000]", code="invalid_arguments")
    if args.scenes_dir is not None and not Path(args.scenes_dir).is_dir():
        raise InvalidInput("--scenes-dir must be an existing directory", code="invalid_arguments", field="scenes_dir")
    if not args.config:  # before any process starts: a taken port is the user's to fix, not a crash in zenoh
        from clients.launcher import require_free, tcp_host_port
        from service.config import DEFAULT_ENDPOINT

        if (hp := tcp_host_port(args.listen or DEFAULT_ENDPOINT)) is not None:
            require_free(*hp, "the service endpoint", "--listen ENDPOINT")
    opts = ServerOptions(config_file=args.config, listen=args.listen, workers=args.workers, queue_max=args.queue,
                         arm=args.arm, planner_factory=args.planner_factory, max_plans=args.max_plans,
                         instance_id=args.instance_id, dask=args.dask,
                         scenes_dir=None if args.scenes_dir is None else str(Path(args.scenes_dir).resolve()),
                         executor=ExecutorConfig(heartbeat_timeout_s=args.heartbeat_ms / 1e3))
    serve(opts)
    return None


def _sim_arm(args: argparse.Namespace) -> dict:
    import math

    from clients.sim_arm import run_sim_arm

    if args.watchdog_cycles < 1 or not math.isfinite(args.wait) or args.wait < 0 or (
            args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0)):
        raise InvalidInput("--watchdog-cycles must be >= 1, --wait >= 0 and --duration > 0 (finite)", code="invalid_arguments")
    import re

    from service.config import ARM_ID_RE

    if not re.fullmatch(ARM_ID_RE, args.arm_id):
        raise InvalidInput(f"--arm-id must match {ARM_ID_RE} (one key chunk)", code="invalid_arguments", field="arm_id")

    from clients.sim_plant import PlantMismatch

    plant = None
    if args.plant_seed is not None:
        plant = PlantMismatch(seed=args.plant_seed, mass_rel=args.mass_error, com_rel=args.com_error,
                              friction_nm=args.friction, damping_nms=args.damping, delay_cycles=args.actuation_delay)
        try:
            plant.validate()
        except ValueError as e:
            raise InvalidInput(f"{e}; fix --mass-error/--com-error/--friction/--damping/--actuation-delay",
                               code="invalid_arguments") from None
    return run_sim_arm(connect=args.connect, config_file=args.config, arm=args.arm, q0=_parse_joints(args.q0),
                       scene_file=args.scene, wait_s=args.wait, duration_s=args.duration,
                       watchdog_cycles=args.watchdog_cycles, monitor=not args.no_monitor,
                       monitor_scene=args.monitor_scene, arm_id=args.arm_id, plant=plant)


def _clear_fault(args: argparse.Namespace) -> dict:
    import re

    from service.config import ARM_ID_RE

    from .client import Client

    if not re.fullmatch(ARM_ID_RE, args.arm_id):
        raise InvalidInput(f"--arm-id must match {ARM_ID_RE} (one key chunk)", code="invalid_arguments", field="arm_id")
    with Client(connect=args.connect, config_file=args.config, arm=args.arm) as c:
        return c.clear_fault(args.arm_id)


def render_cleared(doc: dict, console) -> None:
    from rich.markup import escape

    fault = doc.get("cleared") or {}
    console.print(f"[bold green]arm {escape(doc['arm_id'])}: fault cleared[/] ({escape(str(fault.get('reason', '')))}); "
                  "it is idle and takes setpoints again")


def register(sub, common) -> None:
    p = command(sub, common, "arm", "Requests to an arm controller (docs/PROTOCOL.md).", lambda args: p.print_help())
    arm_sub = p.add_subparsers(dest="arm_command", metavar="REQUEST")
    q = command(arm_sub, common, "clear-fault", "Clear the fault of an arm at rest (as the xArm SDK's clean_error, "
                "motion_enable, set_state(0)); refused while it moves or has no fault.", _clear_fault, render_cleared)
    q.add_argument("--connect", metavar="ENDPOINT", help="the service's endpoint (default tcp/127.0.0.1:7447)")
    q.add_argument("--config", metavar="FILE.json5", help="any zenoh config file")
    q.add_argument("--arm", default="xarm6", help="key prefix adl/<arm> (default xarm6)")
    q.add_argument("--arm-id", default="arm0", help="the arm controller whose fault to clear (default arm0)")


    p = command(sub, common, "serve", "Run the zenoh planning and execution service (docs/PROTOCOL.md).", _serve)
    p.add_argument("--config", metavar="FILE.json5", help="any zenoh config file (router, client, TLS, ACL)")
    p.add_argument("--listen", metavar="ENDPOINT", help="listen endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--workers", type=int, default=1, help="planning worker processes (default 1)")
    p.add_argument("--queue", type=int, default=8, help="requests that may wait for a worker before `busy` (default 8)")
    p.add_argument("--max-plans", type=int, default=64, help="plans kept in the store (LRU, default 64)")
    p.add_argument("--arm", default="xarm6", help="key prefix adl/<arm> (default xarm6)")
    p.add_argument("--heartbeat-ms", type=float, default=40.0,
                   help="abort execution after this long without arm state (default 40 ms)")
    p.add_argument("--instance-id", metavar="ID", help="this instance's id in adl/<arm>/alive/service/<id> and "
                   "adl/<arm>/instances/<id>/... (default: host-pid-random)")
    p.add_argument("--scenes-dir", metavar="DIR", help="let plan and feasibility requests name scene files inside "
                   "DIR (resolved, symlinks too; nothing outside it). Default: no paths, only shipped scene names and "
                   "inline scene documents (docs/SECURITY.md)")
    p.add_argument("--dask", metavar="SCHEDULER", help="answer feasibility queries on this Dask cluster: tcp://HOST:8786, "
                   "or `local` (--workers processes on this machine) (docs/FEASIBILITY.md)")
    p.add_argument("--planner-factory", default="planner.api:Planner", help=argparse.SUPPRESS)  # tests

    p = command(sub, common, "sim-arm", "Run the simulated xArm6 controller (MuJoCo) on zenoh.", _sim_arm)
    p.add_argument("--config", metavar="FILE.json5", help="any zenoh config file")
    p.add_argument("--connect", metavar="ENDPOINT", help="the service's endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--arm", default="xarm6", help="key prefix adl/<arm> (default xarm6)")
    p.add_argument("--arm-id", default="arm0", help="this controller's id: token adl/<arm>/alive/arm/<id>, state on "
                   "adl/<arm>/state/<id>; applies only setpoints carrying it (default arm0)")
    p.add_argument("--q0", nargs=6, metavar="Q", help="initial joints, rad (default all zero)")
    p.add_argument("--scene", metavar="SCENE", help="scene file (.json scene document in either frame, or .yaml) for contact reporting")
    p.add_argument("--watchdog-cycles", type=int, default=3,
                   help="stop after this many 4 ms cycles without a setpoint while moving (default 3)")
    p.add_argument("--wait", type=float, default=30.0, help="seconds to wait for the service at start (default 30)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until signalled)")
    p.add_argument("--no-monitor", action="store_true", help="do not run the independent invariant monitor (clients/invariants.py)")
    g = p.add_argument_group("plant mismatch (clients/sim_plant.py): the simulated arm differs from the model")
    g.add_argument("--plant-seed", type=int, default=None, metavar="N",
                   help="turn the mismatch on, drawn from this seed (default: off, the plant equals the model)")
    g.add_argument("--mass-error", type=float, default=0.10, help="link masses off by up to this fraction (default 0.10)")
    g.add_argument("--com-error", type=float, default=0.10, help="centres of mass off by up to this fraction (default 0.10)")
    g.add_argument("--friction", type=float, default=0.05,
                   help="Coulomb friction of joints 1-2, N m, less down the arm (default 0.05)")
    g.add_argument("--damping", type=float, default=0.1,
                   help="viscous damping of joints 1-2, N m s/rad, less down the arm (default 0.1)")
    g.add_argument("--actuation-delay", type=int, default=1, help="torque applied this many 4 ms cycles late (default 1)")
    p.add_argument("--monitor-scene", default="default",
                   help="scene the monitor checks clearance against when a plan does not name one (default: default)")
