"""Faults with real processes on loopback (issue 8 §4); outcomes documented in docs/RELIABILITY.md.

This VM loses its CPU for 40-150 ms at a time: a run that ends *before* the fault is injected is retried
once, and only on measured evidence of such a stall (``retry_on_stall``: the streamer's cycle lateness or
a gap in the arm's state stream by its own clock), never after an ``arm_fault``; the product's 40 ms
heartbeat and 3-cycle watchdog stay as shipped. No pytest reruns.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from core.arm import DT
from harness.e2e_helpers import Recorder, execute_until_done, retry_on_stall, stall_evidence
from harness.procs import ROOT, _env, free_port, plan_from_arm, ready_client, service, sim_arm, terminate, wait_for
from tests.reliability.helpers import CuttableProxy, arm_events

pytestmark = pytest.mark.e2e
LONG = [1.0, -0.3, -0.5, 0.6, 0.5, 0.8]  # ~3.1 s from zero
HOME = [0.0, 0.0, -0.2, 0.0, 0.3, 0.0]
ATTEMPTS = 2  # the second only after a measured stall (retry_on_stall fails the test otherwise)


def _goal(c):
    import numpy as np

    q = np.array(c.status()["arm"]["q"])
    return HOME if np.abs(q - np.array(HOME)).max() > 0.5 else LONG


def _executes_to_done(c) -> int:
    """After a fault: a new execution finishes (one retry on a measured stall); the attempts it took."""
    _, _, done, tries = execute_until_done(c, _goal(c))
    assert done["event"] == "done", done
    return len(tries)


def _following(c, timeout=1.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if c.status()["state"] == "following":
            return True
        time.sleep(0.02)
    return False


def test_sigkill_of_the_service_mid_execution_arm_watchdog_stops_within_3_cycles(tmp_path):
    """The arm's own watchdog (default 3 cycles) is all that is left: it must stop, jerk-limited."""
    port = free_port()
    early: list = []
    with sim_arm(tmp_path, port, name="arm") as arm:
        for attempt in range(ATTEMPTS):
            with service(tmp_path, port, heartbeat_ms=250) as svc:
                c = ready_client(port)
                rec = Recorder(c)
                try:
                    t_from = time.monotonic()
                    plan = plan_from_arm(c, _goal(c))
                    ex = c.execute(plan["plan_id"])
                    time.sleep(0.7)
                    st = c.status()
                    if st["state"] != "following" or st["arm"]["mode"] != "tracking":
                        retry_on_stall(early, rec, t_from, ex.wait(5), "following when the service is killed")
                        continue
                    n_before = len(arm_events(tmp_path / f"arm-{port}.log", "watchdog_stop"))
                    t_kill = time.monotonic()
                    os.killpg(svc.pid, signal.SIGKILL)
                finally:
                    rec.close()
                    c.close()
                log = tmp_path / f"arm-{port}.log"
                wait_for(lambda: len(arm_events(log, "at_rest")) > 0 and arm_events(log, "at_rest")[-1]["t_mono"] > t_kill,
                         10, "arm at rest after the service died")
                wd = [e for e in arm_events(log, "watchdog_stop")[n_before:] if e["t_mono"] >= t_kill]
                if not wd:  # the arm was not tracking any more when the kill landed: a stall in between
                    retry_on_stall(early, rec, t_from, None, "the arm tracking when the kill landed", t_to=t_kill)
                    continue
                rest = [e for e in arm_events(log, "at_rest") if e["t_mono"] > wd[0]["t_mono"]][0]
                print(f"\nwatchdog stop after {wd[0]['missed_cycles']} missed cycles, "
                      f"{wd[0]['since_last_setpoint_ms']} ms after the last setpoint (wall clock, includes VM stalls); "
                      f"stop {rest['stop_s']} s, peak jerk {rest['max_jerk']:.2f} <= {rest['jerk_limit']}, "
                      f"early aborts {len(early)}")
                assert wd[0]["missed_cycles"] == 3
                assert rest["max_jerk"] <= rest["jerk_limit"] * (1 + 1e-3) + 1e-3
                assert rest["max_acceleration"] <= rest["acceleration_limit"] * (1 + 1e-6)
                assert arm.poll() is None  # the arm process survives its service
                return


def test_client_disappears_mid_execution_default_policy_stops(tmp_path):
    """The user's UI process dies: its liveliness token goes, the service stops the arm (client_lost)."""
    port = free_port()
    with service(tmp_path, port, heartbeat_ms=250), sim_arm(tmp_path, port, watchdog_cycles=60):
        obs = ready_client(port)
        rec = Recorder(obs)
        early: list = []
        try:
            for attempt in range(ATTEMPTS):
                t_from = time.monotonic()
                proc = subprocess.Popen([sys.executable, "-m", "tests.reliability.client_proc", str(port),
                                         *map(str, _goal(obs))], cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                                        stderr=subprocess.DEVNULL, start_new_session=True, text=True)
                try:
                    line = json.loads(proc.stdout.readline())
                    eid = line["execution_id"]
                    if not _following(obs):
                        retry_on_stall(early, rec, t_from, obs.wait(eid, 10), "following before the client is killed")
                        continue
                    time.sleep(0.3)
                    t_kill = time.monotonic()
                    os.killpg(proc.pid, signal.SIGKILL)
                    ev = obs.wait(eid, 10)
                finally:
                    terminate(proc)
                if ev["event"] == "aborted" and ev["reason"] == "arm_heartbeat_lost" and ev["_recv"] - t_kill < 0:
                    retry_on_stall(early, rec, t_from, ev, "following when the client is killed")
                    continue
                print(f"\nclient killed -> {ev['event']} ({ev.get('reason')}) {(ev['_recv'] - t_kill) * 1e3:.0f} ms later")
                assert ev["event"] == "aborted" and ev["reason"] == "client_lost", ev
                assert ev["_recv"] - t_kill < 2.0  # the TCP close is seen at once; the lease (1 s) bounds it otherwise
                wait_for(lambda: obs.status()["state"] == "idle", 10, "executor idle")
                assert max(abs(v) for v in obs.status()["arm"]["q"]) < 10  # arm still reporting
                return
        finally:
            rec.close()
            obs.close()


def test_on_client_loss_continue_is_honoured(tmp_path):
    port = free_port()
    with service(tmp_path, port, heartbeat_ms=250), sim_arm(tmp_path, port, watchdog_cycles=60):
        obs = ready_client(port)
        rec = Recorder(obs)
        from clients.client import Client

        early: list = []
        try:
            for attempt in range(ATTEMPTS):
                t_from = time.monotonic()
                c = Client(connect=f"tcp/127.0.0.1:{port}")
                plan = plan_from_arm(c, _goal(c))
                ex = c.execute(plan["plan_id"], on_client_loss="continue")
                time.sleep(0.3)
                c.close()  # token gone
                ev = obs.wait(ex.execution_id, 15)
                if ev["event"] == "aborted" and ev["reason"] != "client_lost":  # client_lost is the product's fault
                    retry_on_stall(early, rec, t_from, ev, "the execution to done without its client")
                    continue
                assert ev["event"] == "done", ev
                return
        finally:
            rec.close()
            obs.close()


def test_network_interruption_between_service_and_arm_stops_and_recovers(tmp_path):
    """The arm reaches the service through a loopback proxy; cutting it mid-execution = a broken link."""
    port, pport = free_port(), free_port()
    proxy = CuttableProxy(pport, port)
    try:
        with service(tmp_path, port, heartbeat_ms=40), sim_arm(tmp_path, pport, name="arm"):
            c = ready_client(port)
            rec = Recorder(c, links=[proxy])  # its stalls are evidence too
            early: list = []
            try:
                for attempt in range(ATTEMPTS):
                    t_from = time.monotonic()
                    plan = plan_from_arm(c, _goal(c))
                    ex = c.execute(plan["plan_id"])
                    if not _following(c) or (time.sleep(0.5) or c.status()["state"] != "following"):
                        retry_on_stall(early, rec, t_from, ex.wait(10), "following before the cut")
                        wait_for(lambda: c.status()["state"] == "idle", 10, "idle")
                        continue
                    # cut while the arm's states arrive on time (not inside a stall already under way)
                    wait_for(lambda: time.monotonic() - rec.last_state()[0] <= 0.020, 1.0, "a fresh arm state",
                             interval=0.001)
                    t_cut = proxy.cut()
                    last_state = rec.last_state()[0]
                    ev = ex.wait(5)
                    print(f"\nlink cut -> {ev['event']} ({ev.get('reason')}) {(ev['_recv'] - t_cut) * 1e3:.1f} ms after the cut, "
                          f"{(ev['_recv'] - last_state) * 1e3:.1f} ms after the last state; attempts {attempt + 1}")
                    assert ev["event"] == "aborted" and ev["reason"] in ("arm_heartbeat_lost", "arm_absent")
                    assert ev["_recv"] - max(last_state, t_cut) < 0.100 or ev["_recv"] - last_state < 0.100
                    alog = tmp_path / f"arm-{pport}.log"
                    # the arm stops on its own: a watchdog stop after the cut (or, if a stall had just made it
                    # start one, that stop) ends at rest
                    wait_for(lambda: any(e["t_mono"] >= t_cut for e in arm_events(alog, "at_rest")), 5, "arm at rest")
                    wd = [e for e in arm_events(alog, "watchdog_stop") if e["t_mono"] >= t_cut - 0.2]
                    assert wd and wd[0]["missed_cycles"] == 3
                    time.sleep(1.5)
                    proxy.restore()
                    wait_for(lambda: c.status()["arm"]["alive"] and (c.status()["arm"]["state_age_ms"] or 1e9) < 100,
                             30, "arm back after the link returned")
                    wait_for(lambda: c.status()["state"] == "idle", 10, "idle")
                    _, _, done, tries = execute_until_done(c, _goal(c), rec=rec)  # one retry on a measured stall
                    assert done["event"] == "done"
                    print(f"recovered: a new execution finished (attempts {len(tries)}); proxy connections {proxy.accepted}")
                    return
            finally:
                rec.close()
                c.close()
    finally:
        proxy.close()


class _Observed:
    """What ``stall_evidence`` reads of a Recorder: arm states by receive time, and the links they cross."""

    def __init__(self, gaps_s=(), links=()):
        t = 1000.0 + np.concatenate([[0.0], np.cumsum([DT] * 20 + list(gaps_s) + [DT] * 20)])
        self.lock, self.links, self.state_times = threading.Lock(), tuple(links), [(float(r), float(r)) for r in t]


def _heartbeat_abort(age_ms):
    return {"event": "aborted", "reason": "arm_heartbeat_lost", "last_state_age_ms": age_ms}


def test_a_gap_is_a_stall_at_40_ms_or_when_it_explains_the_heartbeat_aborts_state_age():
    """Retry evidence (``stall_evidence``): a 40 ms gap in the arm's states is a stall; a shorter one only
    explains a heartbeat abort whose measured state age it is within two 4 ms cycles of."""
    window = (999.0, 1002.0)
    assert stall_evidence(_Observed([0.041]), *window) is not None
    assert stall_evidence(_Observed([0.036]), *window) is None
    assert stall_evidence(_Observed([0.036]), *window, _heartbeat_abort(41.4)) is not None
    assert stall_evidence(_Observed([0.020]), *window, _heartbeat_abort(41.4)) is None
    assert stall_evidence(_Observed([0.020]), *window, {"event": "aborted", "reason": "arm_fault"}) is None


def test_the_cuttable_link_measures_its_own_stall_as_retry_evidence():
    """The link's lateness is retry evidence (``Recorder.links``), so it must see a stall that happened and
    none where there was none: the link process is stopped (SIGSTOP) for 120 ms."""
    proxy = CuttableProxy(free_port(), free_port())
    try:
        time.sleep(0.2)
        t0 = time.monotonic()
        os.kill(proxy.pid, signal.SIGSTOP)
        time.sleep(0.12)
        os.kill(proxy.pid, signal.SIGCONT)
        t1 = time.monotonic()
        assert 0.115 <= proxy.longest_stall_s(t0, t1) < 1.0
        assert proxy.longest_stall_s(t0 - 3600, t0 - 3599) == 0.0
        seen = _Observed(links=[proxy])  # its arm states show no gap: the link is the only evidence
        assert stall_evidence(seen, t0, t1, _heartbeat_abort(41.4)).startswith("link stalled")
        assert stall_evidence(seen, t0, t1).startswith("link stalled")
        assert stall_evidence(seen, t0 - 3600, t0 - 3599, _heartbeat_abort(41.4)) is None
    finally:
        proxy.close()


def test_service_restart_serves_again_without_manual_steps(tmp_path):
    """SIGKILL the service, start it again on the same endpoint: the arm reconnects by itself."""
    port = free_port()
    with sim_arm(tmp_path, port, watchdog_cycles=60):
        with service(tmp_path, port, heartbeat_ms=250) as svc:
            c = ready_client(port)
            first = c.status()["uptime_s"]
            c.close()
            os.killpg(svc.pid, signal.SIGKILL)
            svc.wait(5)
        t0 = time.monotonic()
        with service(tmp_path, port, heartbeat_ms=250):
            c = ready_client(port, timeout=60)
            try:
                back = time.monotonic() - t0
                assert c.status()["uptime_s"] < back + 1 and first >= 0
                print(f"\nrestarted service serving with the arm after {back:.1f} s; execution done "
                      f"(attempts {_executes_to_done(c)})")
            finally:
                c.close()


def test_sigkill_of_the_streamer_mid_execution_arm_stops_and_the_service_restarts_it(tmp_path):
    """The streamer process (stream + zenoh front end) dies alone: the arm's watchdog stops it; the server
    process sees the death, starts a new streamer on the same endpoint, and executions work again."""
    port = free_port()
    with sim_arm(tmp_path, port, name="arm", watchdog_cycles=3), service(tmp_path, port, heartbeat_ms=250) as svc:
        log = tmp_path / f"arm-{port}.log"
        early: list = []
        for attempt in range(ATTEMPTS):
            c = ready_client(port)
            rec = Recorder(c)
            try:
                st = c.status()
                pid, restarts = st["streamer"]["pid"], st["streamer"]["restarts"]
                assert pid not in (None, svc.pid)
                t_from = time.monotonic()
                plan = plan_from_arm(c, _goal(c))
                ex = c.execute(plan["plan_id"])
                time.sleep(0.7)
                st = c.status()
                if st["state"] != "following" or st["arm"]["mode"] != "tracking":
                    retry_on_stall(early, rec, t_from, ex.wait(5), "following when the streamer is killed")
                    continue
                n_before = len(arm_events(log, "watchdog_stop"))
                t_kill = time.monotonic()
                os.kill(pid, signal.SIGKILL)
            finally:
                rec.close()
                c.close()
            wait_for(lambda: any(e["t_mono"] > t_kill for e in arm_events(log, "at_rest")), 10, "arm at rest")
            wd = [e for e in arm_events(log, "watchdog_stop")[n_before:] if e["t_mono"] >= t_kill]
            if not wd:  # the arm was not tracking any more when the kill landed: a stall in between
                retry_on_stall(early, rec, t_from, None, "the arm tracking when the kill landed", t_to=t_kill)
                continue
            assert wd[0]["missed_cycles"] == 3
            assert svc.poll() is None  # the server process lives on
            c = ready_client(port, timeout=60)
            try:
                st = c.status()
                assert st["streamer"]["up"] and st["streamer"]["restarts"] == restarts + 1 and st["streamer"]["pid"] != pid
                print(f"\nstreamer killed -> arm watchdog after {wd[0]['missed_cycles']} cycles; new streamer pid "
                      f"{st['streamer']['pid']}; execution done (attempts {_executes_to_done(c)})")
            finally:
                c.close()
            return


def test_sigkill_of_the_server_process_alone_streamer_stops_the_arm_and_exits(tmp_path):
    """Only the server process dies (not its process group): the streamer sees its pipe close, streams a
    jerk-limited stop itself (no watchdog needed) and exits, so no orphan keeps the endpoint."""
    port = free_port()
    early: list = []
    with sim_arm(tmp_path, port, name="arm", watchdog_cycles=60):
        for attempt in range(ATTEMPTS):
            with service(tmp_path, port, heartbeat_ms=250) as svc:
                c = ready_client(port)
                rec = Recorder(c)
                try:
                    pid = c.status()["streamer"]["pid"]
                    t_from = time.monotonic()
                    plan = plan_from_arm(c, _goal(c))
                    ex = c.execute(plan["plan_id"])
                    if not _following(c) or (time.sleep(0.4) or c.status()["state"] != "following"):
                        retry_on_stall(early, rec, t_from, ex.wait(10), "following when the server is killed")
                        continue
                    t_kill = time.monotonic()
                    os.kill(svc.pid, signal.SIGKILL)
                    ev = ex.wait(10)
                finally:
                    rec.close()
                    c.close()
                if ev["event"] == "aborted" and ev.get("reason") != "client_lost":  # a stall got there first?
                    retry_on_stall(early, rec, t_from, ev, "the streamer's own stop after the kill", t_to=t_kill)
                    continue
                assert ev["event"] == "stopped", ev
                wait_for(lambda: not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z",
                         10, "the orphaned streamer exits")
                print(f"\nserver killed -> {ev['event']} ({ev.get('reason')}); streamer {pid} exited; early {len(early)}")
                return
