"""`adl-motion demo` (what `make demo` runs): the main job on embedded defaults.

Starts the service and the MuJoCo-simulated arm as separate processes (zenoh peers on loopback,
no router, no hardware), plans every Table 1 ADL through the service and executes them on the
simulated arm (hold_heavy with a 2 kg load, ``DEMO_REQUESTS``), except the ones it only plans and
verifies (``PLANNED_ONLY``: the kinematics-only hold_medicine and jar_lid, and drawer_open beside
Table 1; each line and the report say so), prints a table (ADL, our verdict and reason, the
paper's verdict, planning ms, duration, peak torque, final error) and writes figures and a report
to demo-out/. Exits non-zero if an ADL the paper achieved fails to plan or to execute.

Where the time goes (issue 17; measured on this shared 2-core VM): about 96 s are the executed
motions in real time (the order with the least chained motion, ``DEMO_ORDER``), about 8 s the
service's start-up, 4-7 s the first plan (a cold planning worker), the rest well under a second
between motions; the workspace report is reused, or made while the arm moves (``WorkspaceJob``).

The ADLs run one after the other as a user would ask for them, each from where the previous one
ended (no return home in between). Planning overlaps the motions: a thread plans each ADL from the
end of the previous plan while the arm executes, the first ones while the arm still starts
(``PlanAhead``), and the report's figures are drawn while the last motions run. Every execution
starts with a connection verified from the arm's measured state (``connect``); a plan made ahead
whose start the arm is not at is re-planned from the arm.

This shared VM loses its CPU for 40-150 ms at a time, longer than the product's 40 ms heartbeat
and the arm's 3-cycle (12 ms) watchdog: the demo runs the service with a 250 ms heartbeat and the
arm with a 25-cycle (100 ms) watchdog, says so in its report, and re-plans and retries an
execution such a stall aborted (at most twice). The defaults themselves are checked by the fault
tests (tests/service/test_e2e_faults.py). A stall can also end in an arm fault (the arm's watchdog stops
it, and the stream that resumes is too far from the stopped arm to be taken): the arm keeps that fault
until it is cleared, so the demo says which ADL and why, clears it once and goes on with the next ADL
planned from where the arm stopped (``ArmFaults``); a second fault stops the demo (``arm_fault``, exit 2).
"""

from __future__ import annotations

import json
import queue
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from service.config import DEFAULT_ARM_ID

from .launcher import ChildExited, Children

ROOT_OUT = Path("demo-out")
DEMO_HEARTBEAT_MS = 250
DEMO_WATCHDOG_CYCLES = 25


@dataclass
class AdlOutcome:
    id: str
    table1_no: int
    title: str
    paper_verdict: str
    ok: bool
    reason: str
    detail: str = ""
    plan_ms: float = 0.0
    duration_s: float = 0.0
    peak_torque_nm: list = field(default_factory=list)
    energy_j: float = 0.0
    min_clearance_m: float | None = None
    executed: str = ""  # done / stopped / aborted / "" (not executed)
    final_error_mm: float | None = None
    max_tracking_error_rad: float | None = None
    plan_id: str = ""
    attempts: int = 0
    variant: str = ""  # the way the ADL was planned (door_open: oven / fridge, phone_ear: speaker / ear, ...)
    caveat: str = ""  # what the plan leaves out (kinematics only)
    not_executed: str = ""  # why the demo plans and verifies it but does not execute it (PLANNED_ONLY)
    payload_kg: float | None = None  # the load asked for (DEMO_REQUESTS), None: the catalog's
    route: str = ""  # how the planner got there when it had to choose (``_route``)
    arm_fault: bool = False  # its execution ended in an arm fault (``ArmFaults``)


def free_endpoint(preferred: int = 7447) -> str:
    """tcp/127.0.0.1:7447 unless it is taken (another service running): then a free port. The demo
    starts its own service there and never talks to another one."""
    for port in (preferred, 0):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
                return f"tcp/127.0.0.1:{s.getsockname()[1]}"
            except OSError:
                continue
    raise RuntimeError("no free loopback port")


class ArmStateListener:
    """Keeps the simulated arm's latest reported state (adl/<arm>/state)."""

    def __init__(self, client):
        self.last: dict | None = None
        self._lock = threading.Lock()
        self._sub = client.session.declare_subscriber(client.keys.state, self._on)

    def _on(self, sample) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.last = doc

    def q(self) -> np.ndarray | None:
        with self._lock:
            return None if self.last is None else np.asarray(self.last["q"], dtype=float)

    def fault(self) -> dict | None:
        """The fault the arm reports (its reason, the setpoint it refused), None if none."""
        with self._lock:
            return None if self.last is None else self.last.get("fault")

    def arm_id(self) -> str | None:
        with self._lock:
            return None if self.last is None else self.last.get("arm_id")

    def wait_at_rest(self, timeout: float = 5.0, tol: float = 1e-3) -> bool:
        """Until the arm reports (almost) zero joint velocity: the service refuses to start a motion
        while the arm still moves."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                qd = None if self.last is None else self.last.get("qd")
            if qd is not None and max(abs(v) for v in qd) < tol:
                return True
            time.sleep(0.02)
        return False

    def close(self) -> None:
        self._sub.undeclare()


class Figures:
    """The report's figures drawn on a thread of their own from the trajectories planned ahead, while the arm
    still moves; ``result`` redraws them if an ADL was re-planned since (the executed trajectories)."""

    def __init__(self, out_dir: Path, trajectories: dict[str, dict]):
        self.out_dir, self.drawn = out_dir, dict(trajectories)
        self._figs: list[str] = []
        self._thread = threading.Thread(target=self._draw, name="figures", daemon=True)
        self._thread.start()

    def _draw(self) -> None:
        self._figs = write_figures(self.out_dir, self.drawn)

    def result(self, trajectories: dict[str, dict]) -> list[str]:
        self._thread.join()
        if trajectories.keys() != self.drawn.keys() or any(t is not self.drawn[a] for a, t in trajectories.items()):
            return write_figures(self.out_dir, trajectories)
        return self._figs


class PlanAhead:
    """Plans the ADLs in order on a thread of its own while the arm executes: each from where the previous
    feasible plan ends (the arm will be there), so the next plan is ready when the arm is. ``next()`` gives
    (task, outcome, plan or None, trajectory or None) in order."""

    def __init__(self, client, tasks, seed: int, start):
        """``tasks``: the ADLs in the order the demo runs them; a PLANNED_ONLY one is planned from
        ``start`` (HOME) and the chain goes on from where the previous executed one ends."""
        self._client, self._tasks, self._seed, self._start = client, list(tasks), seed, list(start)
        self._out: queue.Queue = queue.Queue()
        self.trajectories: dict[str, dict] = {}  # as planned ahead, by ADL
        self.finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="plan-ahead", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from planner.adl_catalog import ADL_TASKS

        start = self._start
        table1 = {t.id for t in ADL_TASKS}
        try:
            for task in self._tasks:
                paper = task.paper_verdict if task.id in table1 else NOT_IN_TABLE_1
                o = AdlOutcome(task.id, task.table1_no, task.title, paper, False, "",
                               not_executed=PLANNED_ONLY.get(task.id, ""), payload_kg=DEMO_REQUESTS.get(task.id, {}).get("payload_kg"))
                if o.not_executed:
                    self._out.put((task, o, _plan_adl(self._client, task.id, self._seed, o, self._start), None, None))
                    continue
                # the planner itself first tries the free moves' other goal candidates and, on a door, turns
                # the grasp about the handle (o.route says which it used); only then back to HOME
                plan = _plan_adl(self._client, task.id, self._seed, o, start)
                home = None
                if plan is None and np.abs(np.asarray(start) - np.asarray(self._start)).max() > 1e-6:
                    # refused from where the previous ADL ended: back to the first start, and again from there
                    refused = f"{o.reason}: {o.detail}"
                    home = _plan_joints(self._client, self._start, self._seed, start)
                    if home is not None:
                        plan = _plan_adl(self._client, task.id, self._seed, o, self._start)
                        o.detail = f"planned from HOME (refused from where the previous ADL ended, every goal candidate tried: {refused})"
                traj = self._client.fetch(o.plan_id, timeout=30) if plan is not None else None
                if traj is not None:
                    self.trajectories[task.id] = traj
                    start = traj["q"][-1]
                self._out.put((task, o, plan, traj, home))
            self.finished.set()
        except BaseException as e:  # noqa: BLE001 - re-raised by next() in the demo's thread
            self._out.put(e)

    def next(self, timeout: float = 300.0):
        item = self._out.get(timeout=timeout)
        if isinstance(item, BaseException):
            raise item
        return item


# The order the demo executes the ADLs in (each from where the previous one ended, no return home in
# between; the report lists them in Table 1's order): 77.3 s of motion chained against 83.2 s from HOME
# each (the planner's durations of every executed ADL from HOME and from every other's end, seed 1).
# Chosen as the order with the least motion when it was 96 s; searched again over every order at
# 77.3 s, the best is 76.9 s, so it was kept. An ADL refused from where the previous one ended is
# planned again from HOME, after a move there (PlanAhead).
DEMO_ORDER = ("ground_pick", "closet_hanger", "door_open", "pen_draw", "table_pick", "hold_heavy", "shelf_pick", "feed",
              "phone_ear")
# Planned and verified through the service, from HOME, but not executed (said in the demo's line and
# report): the ADLs whose plan is not the whole task, and the entry beside Table 1.
PLANNED_ONLY = {
    "hold_medicine": "kinematics only (caveat): shown, not executed",
    "jar_lid": "kinematics only (caveat): shown, not executed",
    "drawer_open": "not a Table 1 ADL (door_open is the paper's oven/refrigerator): planned only",
}
NOT_IN_TABLE_1 = "not in Table 1"  # the paper column of drawer_open
DEMO_STOPPED = "demo stopped"  # the execution column of the ADLs left after a second arm fault
# What the demo asks beyond the ADL: hold_heavy with a 2 kg load (10 lb, the paper's, is over the arm's
# rating: refused for payload_limit, as `adl-motion feasibility` shows).
DEMO_REQUESTS = {"hold_heavy": {"payload_kg": 2.0}}


def run_demo(out_dir: Path = ROOT_OUT, seed: int = 1, progress=None) -> dict:
    from planner.adl_catalog import ADL_TASKS, EXTRA_TASKS, PAPER_FEASIBLE
    from core.arm import HOME
    from planner.kinematics import Kinematics

    out_dir.mkdir(parents=True, exist_ok=True)
    ep = free_endpoint()
    kin = Kinematics()
    outcomes: list[AdlOutcome] = []
    trajectories: dict[str, dict] = {}
    say = progress or (lambda msg: None)
    rank = {a: i for i, a in enumerate(DEMO_ORDER + tuple(PLANNED_ONLY))}
    tasks = sorted(ADL_TASKS + tuple(t for t in EXTRA_TASKS if t.id in PLANNED_ONLY), key=lambda t: rank.get(t.id, len(rank) + t.table1_no))
    serve = ["serve", "--listen", ep, "--workers", "1", "--heartbeat-ms", str(DEMO_HEARTBEAT_MS)]
    sim = ["sim-arm", "--connect", ep, "--watchdog-cycles", str(DEMO_WATCHDOG_CYCLES), "--q0", *map(str, HOME)]
    figures = None
    workspace = None
    try:
        with Children() as kids:
            kids.start("the service (adl-motion serve)", serve, out_dir / "service.log")
            kids.start("the simulated arm (adl-motion sim-arm)", sim, out_dir / "sim-arm.log")
            workspace = WorkspaceJob(out_dir / "workspace", seed, say)  # its imports while the children start
            client = _connect(ep, kids, "service_alive")
            listener = None
            try:
                # the first plans are made while the simulated arm still starts (each names its start: HOME)
                ahead = PlanAhead(client, tasks, seed, HOME)  # the arm starts at HOME (--q0)
                say(f"service up on {ep}, planning (logs in {out_dir})")
                _connect(ep, kids, "arm_alive", client)
                say("simulated arm up")
                listener = ArmStateListener(client)

                def before_motion() -> None:
                    nonlocal figures
                    if figures is None and ahead.finished.is_set():  # every plan made: draw while the arm moves
                        figures = Figures(out_dir, ahead.trajectories)
                    workspace.start()  # no-op once started or when reused

                stopped = run_tasks(client, listener, ahead, len(tasks), seed, say, kin, outcomes, trajectories,
                                    before_motion)
            finally:
                if listener is not None:
                    listener.close()
                client.close()
        outcomes.sort(key=lambda o: o.table1_no)
        figs = figures.result(trajectories) if figures is not None else write_figures(out_dir, trajectories)
        report = write_report(out_dir, outcomes, workspace.result(), figs)
        failed = [o.id for o in outcomes if o.paper_verdict == PAPER_FEASIBLE
                  and not (o.ok and (o.executed == "done" or o.not_executed))]
    finally:
        if workspace is not None:
            workspace.close()  # a demo that ends early leaves no report job behind
    return demo_doc(ep, outcomes, failed, report, stopped)


def demo_doc(ep: str, outcomes: list[AdlOutcome], failed: list[str], report: Path, stopped=None) -> dict:
    """The demo's reply; a demo a second arm fault stopped (``stopped``) carries the one error format, so the
    CLI says it and exits 2."""
    doc = {"ok": not failed and stopped is None, "endpoint": ep, "adls": [o.__dict__ for o in outcomes],
           "failed_feasible": failed, "report": str(report)}
    if stopped is not None:
        err = stopped.to_dict()["error"]
        doc["error"] = {**err, "message": f"{err['message']}; what ran is in {report}"}
    return doc


def run_tasks(client, listener, ahead, n_tasks: int, seed: int, say, kin, outcomes: list, trajectories: dict,
              before_motion=lambda: None) -> "AdlMotionError | None":
    """The ADLs as ``ahead`` planned them, executed one after the other (``outcomes`` and ``trajectories``
    filled in order). An execution an arm fault ended is said plainly and the fault cleared once
    (``ArmFaults``); the demo goes on with the next ADL, planned from where the arm is. A second fault
    stops it: the error returned (None when every ADL ran), the ADLs left not executed."""
    faults = ArmFaults(client, listener, say)
    stopped = None
    from_arm = False  # after a fault: the next ADL is planned again from where the arm stopped
    for _ in range(n_tasks):
        task, o, plan, traj, home = ahead.next()
        outcomes.append(o)
        if stopped is not None:
            o.executed, o.detail = DEMO_STOPPED, f"not executed: {stopped.message}"
            continue
        if from_arm and plan is not None and not o.not_executed:
            plan, home = _plan_adl(client, task.id, seed, o), None
            traj = client.fetch(o.plan_id, timeout=30) if plan is not None else None
            if plan is None:
                o.detail = f"refused from where the arm stopped after the fault: {o.detail}"
        if plan is None:
            say(f"{task.id}: infeasible ({o.reason}), planned in {o.plan_ms / 1000:.1f} s")
            continue
        if o.not_executed:
            say(f"{task.id}: planned and verified in {o.plan_ms / 1000:.1f} s ({o.duration_s:.1f} s of motion "
                f"from HOME), not executed: {o.not_executed}")
            continue
        if home is not None:
            ev = _execute_plan(client, listener, home)
            say(f"back to HOME first ({home['duration_s']:.1f} s of motion: {ev}): {task.id} is refused "
                "from where the previous ADL ended")
        before_motion()
        when = "while the arm moved" if trajectories else "before the first motion"
        traj = trajectories[task.id] = _execute(client, listener, task.id, seed, o, traj)
        from_arm = o.arm_fault
        if o.arm_fault:
            stopped = faults.recover(task.id, o)
            continue
        q_arm = listener.q()
        if q_arm is not None and o.executed == "done":
            goal_q = np.asarray(traj["q"][-1])
            o.final_error_mm = float(np.linalg.norm(kin.tcp(q_arm)[:3, 3] - kin.tcp(goal_q)[:3, 3]) * 1000)
        say(f"{task.id}{'' if o.payload_kg is None else f' at {o.payload_kg:g} kg'}: planned in "
            f"{o.plan_ms / 1000:.1f} s ({when}){f'; {o.route}' if o.route else ''}, executed "
            f"{o.duration_s:.1f} s of motion: {o.executed or 'not executed'}"
            + (f" after {o.attempts} attempts" if o.attempts > 1 else ""))
    return stopped


class ArmFaults:
    """The demo's answer to an arm fault (an execution aborted ``arm_fault``, or refused because the arm is in
    fault): say which ADL and why (the reason the arm keeps in its state), clear the fault once the arm is at
    rest (``Client.clear_fault``), and go on; the next ADL starts where the arm stopped (re-planned from the
    arm). A second fault in the same demo is not cleared: ``recover`` returns the error that stops the demo."""

    def __init__(self, client, listener, say):
        self.client, self.listener, self.say = client, listener, say
        self.cleared: list[tuple[str, dict]] = []  # (ADL, the fault cleared)

    def recover(self, adl: str, o: AdlOutcome) -> "AdlMotionError | None":
        from core.errors import AdlMotionError

        from .client import ServiceError

        fault = self.listener.fault() or {}
        why = fault.get("reason") or "the arm gave no reason"
        o.detail = f"arm fault during {adl}: {why}"
        if self.cleared:
            first, first_fault = self.cleared[0]
            self.say(f"{adl}: the arm faulted again ({why}); the demo stops (the first fault, during {first}, "
                     f"was {first_fault.get('reason', 'unexplained')})")
            return AdlMotionError(f"a second arm fault, during {adl} ({why}), after one during {first} "
                                  f"({first_fault.get('reason', 'unexplained')}); the demo stopped", code="arm_fault",
                                  adl=adl, fault=fault, first_adl=first, first_fault=first_fault,
                                  fix="read sim-arm.log in the output folder (its fault and watchdog_stop lines); a "
                                      "machine stall of over 100 ms trips the arm's watchdog: rerun on a quieter machine")
        what = "execution aborted by an arm fault" if o.executed == "aborted" else "execution refused: the arm is in fault"
        self.say(f"{adl}: {what}: {why}; clearing the fault and going on with the next ADL")
        self.listener.wait_at_rest(timeout=5.0)
        try:
            self.client.clear_fault(self.listener.arm_id() or DEFAULT_ARM_ID)
        except ServiceError as e:
            self.say(f"{adl}: the arm's fault could not be cleared ({e.code}: {e.message}); the demo stops")
            return AdlMotionError(f"the arm faulted during {adl} ({why}) and refused to clear it ({e.code}: "
                                  f"{e.message}); the demo stopped", code="arm_fault", adl=adl, fault=fault,
                                  clear_error=e.code, fix="read sim-arm.log in the output folder")
        self.cleared.append((adl, fault))
        o.detail += "; the fault was cleared and the demo went on with the next ADL"
        self.say("fault cleared: the arm is idle; the next ADL is planned from where it stopped")
        return None


def _execute(client, listener, adl: str, seed: int, o: AdlOutcome, traj: dict) -> dict:
    """Executes ``o``'s plan (with a verified connection from the arm); the trajectory executed. A plan made
    ahead whose start the arm is not at (an earlier motion was retried) is re-planned from the arm; an
    execution a stall aborted is re-planned from the arm and retried (at most twice)."""
    from .client import ServiceError

    replanned = False
    for attempt in range(3):
        try:
            final = _run_plan(client, listener, o.plan_id, o.duration_s)
        except ServiceError as e:
            if e.code == "arm_fault":  # the arm is in fault: ``ArmFaults`` clears it, never a retry here
                o.executed, o.arm_fault = "refused", True
                return traj
            if e.code in ("start_mismatch", "arm_moving") and not replanned:
                replanned = True
                o.detail = f"{e.code}: re-planned from the arm"
                if _plan_adl(client, adl, seed, o) is None:
                    return traj
                traj = client.fetch(o.plan_id, timeout=30)
                continue
            o.executed, o.detail = "refused", f"{e.code}: {e.message}"
            return traj
        o.executed = final.get("event", "")
        o.max_tracking_error_rad = final.get("max_tracking_error_rad")
        o.attempts = attempt + 1
        if o.executed != "aborted":
            break
        if final.get("reason") == "arm_fault" or _in_fault(listener):  # e.g. a stall's abort, then the stop refused
            o.arm_fault = True
            return traj
        o.detail = f"execution aborted ({final.get('reason', '')}); retried after re-planning from the arm"
        if _plan_adl(client, adl, seed, o) is None:
            break
        traj = client.fetch(o.plan_id, timeout=30)
    listener.wait_at_rest(timeout=1.0)  # the arm settled on the last setpoint; its state arrived
    return traj


def _in_fault(listener) -> bool:
    """Whether the arm is in fault once it has braked (after an abort the stop streamed to it may be refused)."""
    listener.wait_at_rest(timeout=1.0)
    return listener.fault() is not None


def _plan_joints(client, goal, seed: int, start):
    """A plan from ``start`` to the joint state ``goal`` through the service (None if refused)."""
    from .client import ServiceError

    try:
        return client.plan({"joints": list(goal), "seed": seed, "start": list(start)}, timeout=120)
    except ServiceError:
        return None


def _run_plan(client, listener, plan_id: str, duration_s: float) -> dict:
    """Once the arm is at rest, executes a plan with a verified connection from the arm; its final event."""
    listener.wait_at_rest()
    return client.execute(plan_id, connect=True, timeout=10).wait(timeout=duration_s + 30)


def _execute_plan(client, listener, plan: dict) -> str:
    """Executes a plan (no retries); the final event's name."""
    from .client import ServiceError

    try:
        final = _run_plan(client, listener, plan["plan_id"], plan["duration_s"])
    except ServiceError as e:
        return f"refused ({e.code})"
    listener.wait_at_rest(timeout=1.0)
    return final.get("event", "")


def _plan_adl(client, adl: str, seed: int, o: AdlOutcome, start=None):
    """Plans an ADL through the service from ``start`` (None: from where the arm is, ``start_source``
    "arm"); fills ``o``; None if infeasible."""
    from .client import ServiceError

    req = {"adl": adl, "seed": seed, **DEMO_REQUESTS.get(adl, {}), **({} if start is None else {"start": list(start)})}
    t0 = time.perf_counter()
    try:
        plan = client.plan(req, timeout=120)
    except ServiceError as e:
        o.plan_ms, o.ok, o.reason, o.detail = (time.perf_counter() - t0) * 1000, False, e.code, e.message
        return None
    o.plan_ms = (time.perf_counter() - t0) * 1000
    o.ok, o.reason = True, "ok"
    o.duration_s, o.peak_torque_nm = plan["duration_s"], plan["peak_torque_nm"]
    o.energy_j, o.min_clearance_m, o.plan_id = plan["energy_j"], plan["min_clearance_m"], plan["plan_id"]
    o.variant, o.caveat = plan.get("variant", ""), plan.get("caveat", "")
    o.route = _route(plan)
    return plan


def _route(plan: dict) -> str:
    """What the planner chose where it had to (from the reply's segments): a free move that ends in
    another than the best goal candidate (an IK branch), a swing whose grasp turned about the handle."""
    out = []
    for seg in plan.get("segments", []):
        k = seg.get("goal_candidate")
        if k:
            out.append(f"{seg['label']}: goal candidate {k + 1} of {seg['n_goal_candidates']}")
        out += [f"{seg['label']}: {n}" for n in seg.get("path_notes", ()) if n.startswith("grasp turn")]
    return "; ".join(out)


# The demo's workspace report: fewer samples than `adl-motion workspace` (its defaults take a minute
# here); `adl-motion workspace --out DIR` makes the full one.
DEMO_WORKSPACE = dict(samples=4000, orientations=6, stow_samples=3000, voxel_m=0.15)


def _workspace_options(seed: int):
    from reports.workspace import WorkspaceOptions

    return WorkspaceOptions(seed=seed, **DEMO_WORKSPACE)


def _workspace_main(out: str, seed: int, conn) -> None:
    """The job's process: dies with the demo, yields the CPU to it, sends the report's document (or
    the error) back."""
    import os

    from planner.wire import jsonable
    from reports.workspace import workspace_report

    from .launcher import die_with_parent

    die_with_parent()
    os.nice(10)
    try:
        conn.send(("ok", jsonable(workspace_report(Path(out), _workspace_options(seed)))))
    except Exception as e:  # noqa: BLE001 - the demo's ADL results stand without it
        conn.send(("error", f"{type(e).__name__}: {e}"))


class WorkspaceJob:
    """The workspace report (figures, report.html, extents.json): reused when a previous demo wrote it
    with the same options (delete the folder to recompute), else made in a process of its own at low
    priority while the arm moves (``start``), so that a fresh output folder costs the demo little time
    of its own; ``result`` waits for it, ``close`` stops it if the demo ends first."""

    def __init__(self, out: Path, seed: int, say):
        from dataclasses import asdict

        from planner.wire import jsonable

        self.out, self.seed, self.say, self._proc, self._conn = out, seed, say, None, None
        self.reused: dict | None = None
        cached = out / "extents.json"
        try:
            prev = json.loads(cached.read_text())
            if prev.get("options") == jsonable(asdict(_workspace_options(seed))) and (out / "report.html").exists():
                self.reused = {"ok": True, "cached": True, "report": str(out / "report.html")}
                say(f"workspace report reused from {time.strftime('%Y-%m-%d %H:%M', time.localtime(cached.stat().st_mtime))} "
                    f"({out}; delete it to recompute)")
        except (OSError, ValueError):
            pass

    def start(self) -> None:
        import multiprocessing as mp

        if self.reused is not None or self._proc is not None:
            return
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=False)
        self._proc = ctx.Process(target=_workspace_main, args=(str(self.out), self.seed, child), name="workspace", daemon=True)
        self._proc.start()
        child.close()
        self.say("workspace report: being made while the arm moves (reduced sample counts)")

    def result(self) -> dict:
        if self.reused is not None:
            return self.reused
        self.start()
        try:
            kind, value = self._conn.recv()
        except EOFError:
            kind, value = "error", f"its process exited with code {self._proc.exitcode}"
        self._proc.join(5)
        if kind == "ok":
            self.say(f"workspace report written ({self.out}, reduced sample counts)")
            return value
        self.say(f"workspace report failed: {value}")
        return {"ok": False, "error": value}

    def close(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(5)


def _connect(ep: str, kids, alive: str, client=None, wait_s: float = 60.0):
    """A client of ``ep`` (``client`` if given) once its ``alive`` check (``service_alive`` or
    ``arm_alive``) answers; a child that dies meanwhile is reported."""
    from .client import Client, ServiceUnavailable

    t_end = time.monotonic() + wait_s
    last = None
    while time.monotonic() < t_end:
        if kids.dead is not None:
            raise kids.error()
        try:
            c = client or Client(connect=ep)
            if getattr(c, alive)(timeout=1.0):
                return c
            if client is None:
                c.close()
        except ServiceUnavailable as e:
            last = e
        time.sleep(0.1)
    what = "the service" if alive == "service_alive" else "the simulated arm"
    raise ChildExited(f"{what} did not come up on {ep} within {wait_s:.0f} s ({last})",
                      fix="read service.log and sim-arm.log in the output folder")


def _tcp_paths_figure(plt, path: Path, trajectories: dict[str, dict], kin) -> None:
    """The TCP paths in the wheelchair frame, over the wheelchair and its seated user; legend outside."""
    from planner.scene import Scene
    from reports.workspace import draw_bodies

    scene = Scene.load("default")  # every ADL scene shares the chair, the user and the mount
    fig, (side, top) = plt.subplots(1, 2, figsize=(13, 6.5), layout="constrained")
    for ax, (i, j) in ((side, (0, 2)), (top, (0, 1))):
        draw_bodies(ax, scene, i, j, alpha=0.25)
    for adl, tr in trajectories.items():
        P = kin.tcp_batch(np.asarray(tr["q"]))[:, :3, 3]
        W = (scene.mount[:3, :3] @ P.T).T + scene.mount[:3, 3]  # base -> wheelchair frame
        (line,) = side.plot(W[:, 0], W[:, 2], lw=1.6, label=adl)
        top.plot(W[:, 0], W[:, 1], lw=1.6, color=line.get_color())
        for ax, (i, j) in ((side, (0, 2)), (top, (0, 1))):
            ax.plot(W[-1, i], W[-1, j], "o", ms=4, color=line.get_color())
    side.set(title="lateral view from the right (x forward, z up)", xlabel="x [m]", ylabel="z [m]", aspect="equal")
    top.set(title="top view (x forward, y left)", xlabel="x [m]", ylabel="y [m]", aspect="equal")
    for ax in (side, top):
        ax.grid(True, alpha=0.3)
    fig.legend(loc="outside right center", fontsize=8, title="ADL (dot: end)")
    fig.suptitle("TCP paths of the executed ADLs, wheelchair frame, with the wheelchair and its user")
    fig.savefig(path, dpi=100)
    plt.close(fig)


COLUMNS = (
    ("no.", "the ADL's number in the seed paper's Table 1"),
    ("ADL", "our id of the activity (`adl-motion adls` lists them with their titles)"),
    ("ours", "our verdict: feasible if a collision-free, torque-limited trajectory passed the check of every 4 ms setpoint; "
             "in brackets the way it was planned (variant), * when planned with a caveat (listed below the table)"),
    ("reason", "why not, as a reason code (details below the table); ok when feasible"),
    ("paper", "the verdict the seed paper reports for the same ADL on its real wheelchair-mounted arm "
              "(Table 1: achieved or not achieved); not a result of this run"),
    ("plan [ms]", "wall time of the plan request through the service, retries over goal candidates included"),
    ("duration [s]", "duration of the planned motion"),
    ("peak torque [N·m]", "the largest joint torque over the motion and its joint, gripper and object included"),
    ("energy [J]", "mechanical work at the joints, ∫ Σ|τ·q̇| dt"),
    ("execution", "what the simulated arm did: done, stopped, aborted (a watchdog), refused, or planned only (not "
                  "executed: the kinematics-only ADLs and the drawer, listed below the table)"),
    ("final error [mm]", "distance between the TCP where the simulated arm stopped and where the plan ends"),
)


def write_figures(out_dir: Path, trajectories: dict[str, dict]) -> list[str]:
    """The report's figures (joint torques per ADL, TCP paths); their file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from planner.kinematics import Kinematics
    from planner.robot_model import RobotModel

    lim = RobotModel.default().limits
    kin = Kinematics()
    figs = []
    if trajectories:
        n = len(trajectories)
        fig, axes = plt.subplots(n, 1, figsize=(8, 2.2 * n), sharex=False, squeeze=False)
        for ax, (adl, tr) in zip(axes[:, 0], trajectories.items()):
            t, tau = np.asarray(tr["t"]), np.asarray(tr["tau"])
            for j in range(6):
                ax.plot(t, tau[:, j], label=f"J{j + 1}")
            ax.axhline(lim.torque[1], color="k", lw=0.6, ls="--")
            ax.axhline(-lim.torque[1], color="k", lw=0.6, ls="--")
            ax.set_title(f"{adl}: joint torques (J2 limit dashed)", fontsize=9)
            ax.set_ylabel("N·m")
        axes[-1, 0].set_xlabel("t [s]")
        axes[0, 0].legend(ncol=6, fontsize=7)
        fig.tight_layout()
        fig.savefig(out_dir / "torques.png", dpi=110)
        plt.close(fig)
        figs.append("torques.png")
        _tcp_paths_figure(plt, out_dir / "tcp_paths.png", trajectories, kin)
        figs.append("tcp_paths.png")
    return figs


def write_report(out_dir: Path, outcomes: list[AdlOutcome], workspace: dict | None = None,
                 figs: list[str] = ()) -> Path:
    """demo-out/report.md and results.json (``figs``: the figures' file names, ``write_figures``)."""
    (out_dir / "results.json").write_text(json.dumps([o.__dict__ for o in outcomes], indent=2))
    lines = ["# adl-motion demo report", "", f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')}.", "",
             "| no. | ADL | ours | reason | paper | plan [ms] | duration [s] | peak torque [N·m] | energy [J] | execution | final error [mm] |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for o in outcomes:
        peak = f"J{int(np.argmax(o.peak_torque_nm)) + 1} {max(o.peak_torque_nm):.1f}" if o.peak_torque_nm else ""
        ours = (("feasible" if o.ok else "infeasible") + (f" ({o.variant})" if o.variant else "")
                + ("" if o.payload_kg is None else f" at {o.payload_kg:g} kg") + (" *" if o.caveat else ""))
        lines.append(f"| {o.table1_no} | {o.id} | {ours} | {o.reason} | {o.paper_verdict} | "
                     f"{o.plan_ms:.0f} | {o.duration_s:.1f} | {peak} | {o.energy_j:.1f} | "
                     f"{o.executed or ('planned only' if o.not_executed and o.ok else '-')} | "
                     f"{'' if o.final_error_mm is None else f'{o.final_error_mm:.2f}'} |")
    lines += ["", f"Run order: {', '.join(DEMO_ORDER)} (the least motion between tasks). Each ADL was planned, while "
                  "the arm executed the one before, from where that one ends (the first from HOME), and joined to "
                  "the arm's measured state by a verified connection."]
    shown = [o for o in outcomes if o.not_executed]
    if shown:
        lines += ["", "Planned and verified from HOME, not executed:", ""] + [f"- **{o.id}**: {o.not_executed}." for o in shown]
    loads = [o for o in outcomes if o.payload_kg is not None]
    if loads:
        lines += [""] + [f"{o.id} was planned and executed with a {o.payload_kg:g} kg load (payload_kg); the paper's 10 lb "
                         "(4.54 kg) with the gripper is over the arm's rating and refused for payload_limit "
                         "(`adl-motion feasibility`)." for o in loads]
    routed = [o for o in outcomes if o.route]
    if routed:
        lines += ["", "Where the planner had to choose:", ""] + [f"- **{o.id}**: {o.route}." for o in routed]
    lines += ["", "Columns:", ""] + [f"- **{c}**: {what}." for c, what in COLUMNS]
    caveats = [o for o in outcomes if o.caveat]
    if caveats:
        lines += ["", "Planned with a caveat (*):", ""] + [f"- **{o.id}**: {o.caveat}" for o in caveats]
    lines += ["", "Reasons for infeasible ADLs:", ""]
    lines += [f"- **{o.id}** ({o.reason}): {o.detail}" for o in outcomes if not o.ok]
    faulted = [o for o in outcomes if o.arm_fault]
    if faulted:
        lines += ["", "Arm faults (the arm stops itself and keeps the fault until it is cleared; the demo clears one "
                      "and goes on, a second one stops it):", ""] + [f"- **{o.id}**: {o.detail}." for o in faulted]
    retried = [o for o in outcomes if o.attempts > 1]
    lines += ["", f"Watchdogs in this demo: service heartbeat {DEMO_HEARTBEAT_MS} ms, arm watchdog {DEMO_WATCHDOG_CYCLES} cycles "
                  "(product defaults 40 ms and 3 cycles; this shared VM stalls for 40-150 ms at a time). "
              + (f"Executions retried after a stall: {', '.join(f'{o.id} ({o.attempts} attempts)' for o in retried)}." if retried
                 else "No execution needed a retry.")]
    if workspace and workspace.get("ok", True) and (out_dir / "workspace" / "report.html").exists():
        lines += ["", "Workspace report (reachability, dexterity, ADL extents vs the paper, torques, door passage): "
                      "[workspace/report.html](workspace/report.html)."]
    elif workspace:
        lines += ["", f"Workspace report failed: {workspace.get('error')}"]
    lines += ["", "The assistive page: `adl-motion ui --with-sim` (or `adl-motion ui` beside a running service), "
                  "then open http://127.0.0.1:8765/."]
    lines += [""] + [f"![{f}]({f})" for f in figs]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def render_demo(doc: dict, console) -> None:
    from rich.table import Table

    from .cli import esc

    t = Table(title="every Table 1 ADL through the service, run on the simulated arm")
    for c in ("no.", "ADL", "ours", "paper", "plan [s]", "motion [s]", "peak [N·m]", "run", "error [mm]"):
        t.add_column(esc(c), justify="left" if c in ("ADL", "ours", "paper", "run") else "right", no_wrap=c == "ADL")
    for o in doc["adls"]:
        peak = f"J{int(np.argmax(o['peak_torque_nm'])) + 1} {max(o['peak_torque_nm']):.0f}" if o["peak_torque_nm"] else "-"
        ours = "[green]yes[/]" if o["ok"] else "[red]no[/]"
        paper = {"achieved": "yes", NOT_IN_TABLE_1: "-"}.get(o["paper_verdict"], "no")
        t.add_row(str(o["table1_no"]), o["id"], ours, paper,
                  f"{o['plan_ms'] / 1000:.1f}", f"{o['duration_s']:.1f}" if o["ok"] else "-", peak,
                  o["executed"] or ("plan" if o.get("not_executed") and o["ok"] else "-"),
                  "-" if o["final_error_mm"] is None else f"{o['final_error_mm']:.2f}")
    console.print(t)
    console.print("ours: feasible here; paper: achieved in the seed paper's Table 1 (its verdict, not this run's); "
                  "run plan: planned and verified, not executed")
    for o in doc["adls"]:
        if o.get("not_executed"):
            console.print(esc(f"  {o['id']}: {o['not_executed']}"))
    for o in doc["adls"]:
        if not o["ok"]:
            console.print(esc(f"  {o['id']}: {o['reason']}"))
    console.print(f"[bold green]wrote[/] {esc(doc['report'])} (figures, columns explained, workspace report)")
    console.print("the assistive page: `adl-motion ui --with-sim`")
    if doc["failed_feasible"]:
        console.print(f"[bold red]failed:[/] {', '.join(doc['failed_feasible'])}")


def _demo(args) -> dict:
    from .cli import console

    err = console(stderr=True)
    t0 = time.monotonic()

    def say(msg: str) -> None:  # one line per stage, also when piped (CI)
        err.print(f"{time.monotonic() - t0:6.1f} s  {msg}", highlight=False, markup=False, soft_wrap=True)

    say("demo: starting the service and the simulated arm")
    doc = run_demo(Path(args.out), seed=args.seed, progress=say)
    done = [o for o in doc["adls"] if o["executed"] == "done"]
    motion = sum(o["duration_s"] or 0.0 for o in done)
    say(f"demo: done, {len(done)} of {len(doc['adls'])} ADLs executed; {motion:.1f} s of the "
        f"{time.monotonic() - t0:.1f} s were the arm's motions in real time")
    return doc


def register(sub, common) -> None:
    from .cli import command

    p = command(sub, common, "demo", "The main job: service + simulated arm, every Table 1 ADL planned and executed.", _demo,
                render_demo)
    p.add_argument("--out", default=str(ROOT_OUT), help="output folder (default demo-out/)")
    p.add_argument("--seed", type=int, default=1)


__all__ = ["run_demo", "register"]
