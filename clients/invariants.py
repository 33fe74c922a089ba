"""An independent safety-invariant monitor of a received setpoint stream (issue 8, docs/RELIABILITY.md).

The simulated arm runs it on every setpoint it accepts; the benchmarks and property tests run it on
whole streams. It shares **no code** with the planner's verification (``planner/verification.py``,
pinocchio RNEA, the FCL/numpy checker): it recomputes from the 4 ms samples themselves, with

* joint limits (position, and velocity / acceleration / jerk both as sent and as finite
  differences of consecutive samples) -- the limit *numbers* come from the robot model's data;
* joint torques from **MuJoCo's** inverse dynamics (``mj_inverse``) on the exported URDF, with the
  payload as a point mass at the TCP, against the URDF effort limits;
* clearance from **MuJoCo's** collision pipeline: the arm's capsules (collision_models/arm.yaml)
  against the scene's primitives (the ``export-scene`` document), each scene body's ``margin_m``,
  pairs of the allowed-collision matrix (arm.yaml + the scene's ``allowed_collisions``) skipped;
* near-user speed: the TCP speed between consecutive samples (finite difference of MuJoCo's
  kinematics) against the strictest limit of the user regions the gripper is within 0.30 m of, at
  either end (0.15 m/s head and face, 0.25 m/s any other user region, 1.0 m/s elsewhere;
  docs/SAFETY.md).

Scope (stated, so it can be challenged): attached objects and the per-segment contact allowances
of grasping ADLs are the planner's; with ``check_scene=("user", "wheelchair")`` (the default for
ADL plans) only the user and the wheelchair, which nothing may touch, are checked for clearance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from core.arm import DT


NEAR_M = 0.30
REGION_MPS = {"head": 0.15, "face": 0.15}
BODY_MPS = 0.25
ELSEWHERE_MPS = 1.0


@dataclass(frozen=True)
class Tolerances:
    """Relative slack on the limits (floating point, and the difference of two dynamics models)."""

    pos: float = 1e-6  # rad
    rel: float = 1e-6  # velocity / acceleration as sent
    fd_rel: float = 1e-3  # finite differences
    jerk_abs: float = 1e-3  # rad/s^3 (the stream's qdd is rounded by JSON at 1e-17, so tiny)
    torque_rel: float = 0.02  # MuJoCo vs the planner's pinocchio model (see docs/RELIABILITY.md)
    torque_abs: float = 0.05  # N m
    clearance_m: float = 1e-4
    speed_rel: float = 0.01


@dataclass
class MonitorStats:
    samples: int = 0
    violations: int = 0
    by_check: dict[str, int] = field(default_factory=dict)
    first: list[dict] = field(default_factory=list)  # the first few violations, for reports
    max_torque_ratio: float = 0.0
    min_clearance_m: float = math.inf
    max_speed_ratio: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"samples": self.samples, "violations": self.violations, "by_check": dict(self.by_check),
                "first": self.first[:10], "max_torque_ratio": round(self.max_torque_ratio, 5),
                "min_clearance_m": None if math.isinf(self.min_clearance_m) else round(self.min_clearance_m, 5),
                "max_speed_ratio": round(self.max_speed_ratio, 5)}


class _World:
    """MuJoCo model of the arm (kinematics + dynamics) and the scene's primitives."""

    def __init__(self, robot, scene_doc: dict | None, payload_kg: float, check_groups: tuple[str, ...] | None):
        import mujoco

        from collision_models.arm import load_arm_acm, load_arm_shapes
        from planner.urdf_export import export_urdf

        self.mj = mujoco
        spec = mujoco.MjSpec.from_string(export_urdf(robot))
        for g in list(spec.geoms):  # our own capsules instead of the URDF's cylinder+spheres
            spec.delete(g)
        tcp = np.asarray(robot.tcp_offset, float)
        # The payload is a point mass at the TCP, added to the torques explicitly (J^T m (a_tcp - g)):
        # a massive child body is fused into link6 by MuJoCo's compiler and did not reproduce that.
        self.payload_kg = float(payload_kg)
        self.arm_geoms: list[str] = []
        no_base_body = _missing(spec, "link_base")  # the URDF's base link may be merged into the world
        for i, s in enumerate(load_arm_shapes()):
            body = spec.worldbody if s.parent == "link_base" and no_base_body else spec.body(s.parent)
            a, b = np.asarray(s.a), np.asarray(s.b)
            name = f"arm:{s.link}:{i}"
            if np.linalg.norm(b - a) < 1e-9:
                body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[s.radius, 0, 0], pos=a.tolist(),
                              contype=1, conaffinity=0, margin=0.0, mass=0.0, density=0.0)
            else:
                body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[s.radius, 0, 0],
                              fromto=np.r_[a, b].tolist(), contype=1, conaffinity=0, margin=0.0, mass=0.0, density=0.0)
            self.arm_geoms.append(name)
        self.arm_link = {n: n.split(":")[1] for n in self.arm_geoms}
        self.bodies: list[dict] = []
        acm = {frozenset(p) for p in load_arm_acm()}
        if scene_doc is not None:
            if scene_doc.get("frame", "base") != "base":
                raise ValueError("the invariant monitor needs the scene in the base frame (export-scene --frame base)")
            acm |= {frozenset(p) for p in scene_doc.get("allowed_collisions", [])}
            types = {"box": mujoco.mjtGeom.mjGEOM_BOX, "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
                     "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER}
            for i, b in enumerate(scene_doc.get("bodies", [])):
                if check_groups is not None and b.get("group") not in check_groups:
                    continue
                size = [float(v) for v in b["size"]]
                if b["shape"] == "box":
                    half = [s / 2 for s in size]
                elif b["shape"] == "sphere":
                    half = [size[0], 0, 0]
                else:
                    half = [size[0], size[1] / 2, 0]
                region = b.get("region") if b.get("group") == "user" else None
                margin = float(b.get("margin_m", 0.0))
                reach = max(margin, NEAR_M if region else 0.0) + 0.02  # contacts reported up to this distance
                pose = b.get("pose", {"position": [0, 0, 0], "quaternion_wxyz": [1, 0, 0, 0]})
                name = f"scene:{i}"
                spec.worldbody.add_geom(name=name, type=types[b["shape"]], size=half, pos=pose["position"],
                                        quat=pose.get("quaternion_wxyz", [1, 0, 0, 0]), contype=0, conaffinity=1,
                                        margin=reach)
                self.bodies.append({"geom": name, "name": b["name"], "margin": margin, "region": region})
        spec.option.timestep = DT
        spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._jdata = mujoco.MjData(self.model)
        m = self.model
        self.scene_by_id = {m.geom(b["geom"]).id: b for b in self.bodies}
        self.arm_by_id = {m.geom(n).id: self.arm_link[n] for n in self.arm_geoms}
        self.allowed = {(gid, sid) for gid, link in self.arm_by_id.items() for sid, b in self.scene_by_id.items()
                        if frozenset((link, b["name"])) in acm}
        # torques of the free arm: no contact or joint-limit constraint forces in mj_inverse
        self._no_contact = int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        self.link6 = m.body("link6").id
        self.tcp = tcp
        self.tau_max = np.asarray(robot.limits.torque, float)

    def _jac(self, q) -> np.ndarray:
        mj, m, d = self.mj, self.model, self._jdata
        d.qpos[:] = q
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        p = self._tcp_of(d)
        jacp = np.zeros((3, m.nv))
        mj.mj_jac(m, d, jacp, None, p, self.link6)
        return jacp

    def _payload_torque(self, q, qd, qdd) -> np.ndarray:
        """Point mass at the TCP: tau = J^T m (J qdd + Jdot qd - g), Jdot qd by a central difference along qd."""
        J = self._jac(q)
        h = 1e-6
        jdot_qd = (self._jac(q + h * qd) - self._jac(q - h * qd)) @ qd / (2 * h)
        a = J @ qdd + jdot_qd - self.model.opt.gravity
        return J.T @ (self.payload_kg * a)

    def _tcp_of(self, d) -> np.ndarray:
        return d.xpos[self.link6] + d.xmat[self.link6].reshape(3, 3) @ self.tcp[:3, 3]

    def tcp_position(self) -> np.ndarray:
        return self._tcp_of(self.data)

    def evaluate(self, q, qd, qdd) -> tuple[np.ndarray, dict[str, float], dict[str, float], np.ndarray]:
        """Torques, clearance per checked body, distance of the gripper per user region, TCP position."""
        mj, m, d = self.mj, self.model, self.data
        d.qpos[:] = q
        d.qvel[:] = qd
        d.qacc[:] = qdd
        m.opt.disableflags |= self._no_contact  # torques: the free arm (contacts are distances, not forces)
        mj.mj_inverse(m, d)
        tau = d.qfrc_inverse.copy()
        m.opt.disableflags &= ~self._no_contact
        if self.payload_kg > 0:
            tau += self._payload_torque(np.asarray(q, float), np.asarray(qd, float), np.asarray(qdd, float))
        mj.mj_kinematics(m, d)
        mj.mj_collision(m, d)
        clear: dict[str, float] = {}
        region: dict[str, float] = {}
        for c in d.contact[: d.ncon]:
            g1, g2 = int(c.geom[0]), int(c.geom[1])
            if g1 in self.scene_by_id:
                g1, g2 = g2, g1
            if g1 not in self.arm_by_id or g2 not in self.scene_by_id or (g1, g2) in self.allowed:
                continue
            b = self.scene_by_id[g2]
            dist = float(c.dist)
            if dist < clear.get(b["name"], math.inf):
                clear[b["name"]] = dist
            if b["region"] and self.arm_by_id[g1] == "gripper" and dist < region.get(b["region"], math.inf):
                region[b["region"]] = dist
        return tau, clear, region, self.tcp_position()


def _missing(spec, name: str) -> bool:
    try:
        return spec.body(name) is None
    except Exception:  # noqa: BLE001
        return True


def speed_limit(region_dist: dict[str, float]) -> float:
    lim = ELSEWHERE_MPS
    for r, dist in region_dist.items():
        if dist < NEAR_M:
            lim = min(lim, REGION_MPS.get(r, BODY_MPS))
    return lim


class InvariantMonitor:
    """Feed it the setpoints as they arrive (``feed``) or a whole stream (``check_stream``)."""

    def __init__(self, robot=None, scene_doc: dict | None = None, payload_kg: float = 0.0, dt: float = DT,
                 tol: Tolerances = Tolerances(), check_groups: tuple[str, ...] | None = None,
                 geometry: bool = True, max_reports: int = 20):
        from planner.robot_model import RobotModel

        self.robot = robot or RobotModel.default()
        lim = self.robot.limits
        self.lo, self.hi = np.asarray(lim.lower, float), np.asarray(lim.upper, float)
        self.v, self.a, self.j = (np.asarray(x, float) for x in (lim.velocity, lim.acceleration, lim.jerk))
        self.dt, self.tol, self.max_reports = dt, tol, max_reports
        self.geometry = geometry
        self.world = _World(self.robot, scene_doc, payload_kg, check_groups) if geometry else None
        self.stats = MonitorStats()
        self._prev: tuple | None = None  # (q, qd, qdd, tcp, speed limit, k) of the previous sample
        self.stream_id: str | None = None

    def reset(self, stream_id: str | None = None) -> None:
        """A new stream (execution): finite differences start again."""
        self._prev, self.stream_id = None, stream_id

    def _violation(self, check: str, k: int | None, **detail) -> dict:
        s = self.stats
        s.violations += 1
        s.by_check[check] = s.by_check.get(check, 0) + 1
        v = {"check": check, "sample": k, "stream": self.stream_id, **detail}
        if len(s.first) < self.max_reports:
            s.first.append(v)
        return v

    def feed(self, q, qd, qdd, k: int | None = None) -> list[dict]:
        """Check one sample (and its differences to the previous one); the violations found.

        ``k`` is the sample's index in the stream (the setpoint ``seq`` on the wire): when samples in
        between were not seen (dropped, or superseded within one arm cycle), the differences span the gap.
        """
        tol, out = self.tol, []
        q, qd, qdd = (np.asarray(x, float) for x in (q, qd, qdd))
        self.stats.samples += 1
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))):
            out.append(self._violation("finite", k))
            return out
        if np.any(q < self.lo - tol.pos) or np.any(q > self.hi + tol.pos):
            j = int(np.argmax(np.maximum(self.lo - q, q - self.hi)))
            out.append(self._violation("position", k, joint=j + 1, value=float(q[j])))
        for name, x, lim in (("velocity", qd, self.v), ("acceleration", qdd, self.a)):
            over = np.abs(x) - lim * (1 + tol.rel)
            if np.any(over > 1e-12):
                j = int(np.argmax(over))
                out.append(self._violation(name, k, joint=j + 1, value=float(x[j]), limit=float(lim[j])))
        tcp, lim_v = None, ELSEWHERE_MPS
        if self.world is not None:
            tau, clear, region, tcp = self.world.evaluate(q, qd, qdd)
            ratio = np.abs(tau) / self.world.tau_max
            self.stats.max_torque_ratio = max(self.stats.max_torque_ratio, float(ratio.max()))
            over = np.abs(tau) - (self.world.tau_max * (1 + tol.torque_rel) + tol.torque_abs)
            if np.any(over > 0):
                j = int(np.argmax(over))
                out.append(self._violation("torque", k, joint=j + 1, value=float(tau[j]), limit=float(self.world.tau_max[j])))
            for b in self.world.bodies:
                dist = clear.get(b["name"])
                if dist is None:
                    continue
                self.stats.min_clearance_m = min(self.stats.min_clearance_m, dist)
                if dist < b["margin"] - tol.clearance_m:
                    out.append(self._violation("clearance", k, body=b["name"], distance_m=round(dist, 5),
                                               margin_m=b["margin"]))
            lim_v = speed_limit(region)
        if self._prev is not None:
            pq, pqd, pqdd, ptcp, plim, pk = self._prev
            gap = (k - pk) if (k is not None and pk is not None and k > pk) else 1
            dt = self.dt * gap
            for name, dx, lim in (("velocity_fd", (q - pq) / dt, self.v), ("acceleration_fd", (qd - pqd) / dt, self.a)):
                over = np.abs(dx) - lim * (1 + tol.fd_rel)
                if np.any(over > 0):
                    j = int(np.argmax(over))
                    out.append(self._violation(name, k, joint=j + 1, value=float(dx[j]), limit=float(lim[j])))
            jerk = (qdd - pqdd) / dt
            over = np.abs(jerk) - (self.j * (1 + tol.fd_rel) + tol.jerk_abs)
            if np.any(over > 0):
                j = int(np.argmax(over))
                out.append(self._violation("jerk", k, joint=j + 1, value=float(jerk[j]), limit=float(self.j[j])))
            if tcp is not None and ptcp is not None:
                speed = float(np.linalg.norm(tcp - ptcp)) / dt
                limit = min(lim_v, plim)
                self.stats.max_speed_ratio = max(self.stats.max_speed_ratio, speed / limit)
                if speed > limit * (1 + tol.speed_rel):
                    out.append(self._violation("near_user_speed", k, speed_mps=round(speed, 4), limit_mps=limit))
        self._prev = (q, qd, qdd, tcp, lim_v, k)
        return out

    def check_stream(self, Q, QD, QDD, stream_id: str | None = None) -> list[dict]:
        self.reset(stream_id)
        out: list[dict] = []
        for k in range(len(Q)):
            out.extend(self.feed(Q[k], QD[k], QDD[k], k))
        return out


def check_joint_stream(limits, Q: np.ndarray, QD: np.ndarray, QDD: np.ndarray, dt: float = DT,
                       tol: Tolerances = Tolerances()) -> dict[str, int]:
    """Vectorized joint-limit invariants of a whole stream (the 10,000-case ruckig suite); counts per check."""
    lo, hi = np.asarray(limits.lower), np.asarray(limits.upper)
    v, a, j = (np.asarray(x, float) for x in (limits.velocity, limits.acceleration, limits.jerk))
    Q, QD, QDD = (np.atleast_2d(np.asarray(x, float)) for x in (Q, QD, QDD))
    out = {
        "finite": int((~np.isfinite(Q) | ~np.isfinite(QD) | ~np.isfinite(QDD)).any(axis=1).sum()),
        "position": int(((Q < lo - tol.pos) | (Q > hi + tol.pos)).any(axis=1).sum()),
        "velocity": int((np.abs(QD) > v * (1 + tol.rel) + 1e-12).any(axis=1).sum()),
        "acceleration": int((np.abs(QDD) > a * (1 + tol.rel) + 1e-12).any(axis=1).sum()),
    }
    if len(Q) > 1:
        out["velocity_fd"] = int((np.abs(np.diff(Q, axis=0)) / dt > v * (1 + tol.fd_rel)).any(axis=1).sum())
        out["acceleration_fd"] = int((np.abs(np.diff(QD, axis=0)) / dt > a * (1 + tol.fd_rel)).any(axis=1).sum())
        out["jerk"] = int((np.abs(np.diff(QDD, axis=0)) / dt > j * (1 + tol.fd_rel) + tol.jerk_abs).any(axis=1).sum())
    return out


def scene_document(scene: str | None) -> dict | None:
    """The export-scene document (base frame) of a scene name or JSON path, for the monitor."""
    if not scene:
        return None
    from planner.scene import Scene

    return Scene.load(scene).export("base")
