"""The six ADLs the paper achieved, planned by the real service and executed on the simulated arm.

Real processes, real zenoh on loopback, the real planner in the service's worker, MuJoCo tracking
the streamed setpoints. Measured on the receiving side: final TCP within 2 mm of the plan's goal,
tracking error bounded, setpoints at 250 Hz within 1 %.

This shared VM loses its CPU for 40-150 ms at a time (docs/PROTOCOL.md), which trips the product's
40 ms heartbeat and the arm's 3-cycle watchdog: here the service runs with a 250 ms heartbeat and the
arm with a 60-cycle watchdog, and an execution aborted by such a
stall is re-planned from the arm's state and retried once, only on measured evidence of the stall
(no blanket reruns: tests/conftest.py); every attempt is kept in the assertion messages, and every
execution's independent monitor must count zero violations. The fault tests (tests/service) check the 40 ms default itself.
"""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from core.arm import HOME
from harness.e2e_helpers import Recorder, execute_until_done, monitor_clean, rate_hz
from harness.procs import free_port, ready_client, spawn, terminate
from planner.adl_catalog import FEASIBLE_IN_PAPER
from planner.kinematics import Kinematics

pytestmark = pytest.mark.e2e  # retries only on a measured stall, in _execute


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("adl_e2e")
    port = free_port()
    svc = spawn(["serve", "--listen", f"tcp/127.0.0.1:{port}", "--workers", "1", "--heartbeat-ms", "250"], tmp / "serve.log")
    arm = spawn(["sim-arm", "--connect", f"tcp/127.0.0.1:{port}", "--wait", "30", "--watchdog-cycles", "60",
                 "--q0", *map(str, HOME), "--plant-seed", "0"], tmp / "arm.log")  # the plant is not the model
    try:
        c = ready_client(port, timeout=60)
        rec = Recorder(c)
        yield c, rec, tmp
        rec.close()
        c.close()
    finally:
        terminate(arm)
        terminate(svc)


def _arm_q(c) -> list[float]:
    return [float(v) for v in c.status()["arm"]["q"]]


def _execute(c, rec, request: dict):
    """Plan from the arm's joints (no ``start``) and execute to ``done``: ``execute_until_done`` (every
    execution's independent monitor counts zero violations; one retry at most, only on a measured stall,
    never on ``arm_fault``), back to the task's start before a retry."""
    return execute_until_done(c, request, timeout=None, rec=rec, plan_timeout=120, before_retry=lambda: _go(c, rec, request))


def _go(c, rec, request: dict) -> None:
    """Before retrying an ADL: back to its start (home), wherever the stalled run left the arm."""
    if "adl" not in request:
        return
    plan = c.plan({"joints": list(HOME), "seed": 1, "start": _arm_q(c)}, timeout=60)
    ev = c.execute(plan["plan_id"], timeout=10).wait(timeout=plan["duration_s"] + 30)
    monitor_clean(rec, time.monotonic())
    assert ev["event"] == "done", ev


@pytest.mark.parametrize("adl", FEASIBLE_IN_PAPER)
def test_feasible_adl_executes_on_the_simulated_arm(rig, adl):
    c, rec, _ = rig
    kin = Kinematics()
    plan, ex, ev, tries = _execute(c, rec, {"adl": adl, "seed": 1})
    traj = c.fetch(plan["plan_id"], timeout=30)
    time.sleep(0.2)  # the arm settles on its last setpoint; let its state arrive
    q_arm = np.asarray(_arm_q(c))
    goal_q = np.asarray(traj["q"][-1])
    err_mm = float(np.linalg.norm(kin.tcp(q_arm)[:3, 3] - kin.tcp(goal_q)[:3, 3]) * 1000)
    assert err_mm <= 2.0, (adl, err_mm, tries)
    sp = rec.setpoints(ex.execution_id)
    n = len(sp)
    # in order, nearly all of them: during a VM stall zenoh may drop a few in transit (the arm applies
    # the newest setpoint; its step check allows for the skipped sequence numbers)
    assert n >= len(traj["q"]) * 0.95, (n, len(traj["q"]))
    seqs = [s[1] for s in sp]
    assert seqs == sorted(seqs)
    rate = rate_hz(sp)  # long-run rate, robust to a late burst after a stall
    if ev.get("timing", {}).get("overruns", 0) == 0:
        assert abs(rate - 250.0) <= 2.5, (adl, rate, tries)
    # tracking: the arm's reported joints against the setpoint it had applied (state.seq)
    by_seq = {s[1]: np.asarray(s[2]) for s in sp}
    t_first, t_last = sp[0][0], sp[-1][0]  # seq numbers restart per execution: this one's window only
    with rec.lock:
        states = [s for s in rec.states if t_first <= s[0] <= t_last + 0.05 and s[3] in by_seq]
    assert len(states) > 0.5 * n
    errs = [float(np.max(np.abs(np.asarray(s[1]) - by_seq[s[3]]))) for s in states]
    k = int(np.argmax(errs))
    track = errs[k]
    # PD + inverse-dynamics tracking lags a few mrad in steady motion (the median); after a VM stall
    # of the arm process it applies the newest setpoint, several cycles ahead, and catches up within
    # ~0.1 s: the worst sample bounds that transient
    assert track < 0.3, (adl, track, states[k][0] - t_first, states[k][3], ev.get("max_tracking_error_rad"))
    assert float(np.median(errs)) < 0.01, (adl, float(np.median(errs)))
    # back home for the next ADL
    _execute(c, rec, {"joints": list(HOME), "seed": 1, "scene": "default"})


def test_a_plan_in_an_inline_scene_document_executes(rig):
    """A client's own world, sent as a scene document (no file named): the plan is made in it, and the
    execution's connection is verified in the same document, not refused as an unknown scene."""
    from planner.scene import Scene

    c, rec, _ = rig
    doc = Scene.load("default").export("base")
    doc = dict(doc, name="my_clinic", bodies=doc["bodies"] + [
        {"name": "side_cabinet", "shape": "box", "size": [0.3, 0.3, 0.6],
         "pose": {"position": [0.2, 0.9, 0.3], "quaternion_wxyz": [1, 0, 0, 0]}, "margin_m": 0.02}])
    plan, ex, ev, tries = _execute(c, rec, {"joints": [0.3, -0.4, -0.9, 0.0, 1.3, 0.0], "seed": 1, "scene": doc})
    assert plan["scene"].startswith("document:my_clinic@") and ev["event"] == "done", (plan.get("scene"), ev, tries)
    _execute(c, rec, {"joints": list(HOME), "seed": 1, "scene": doc})  # and back, in the same world
