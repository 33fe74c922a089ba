"""Workspace analysis of the wheelchair-mounted xArm6 (docs/WORKSPACE.md): the seed's Figures 4-7
reproduced from our own plans, plus a dexterity map and the door-passage (stow) question.

Everything is computed in the ``wheelchair`` frame (x forward, y left, z up, floor level):

- reachable workspace: TCP positions of collision-free configurations sampled uniformly over the
  joint limits (J1, J4, J6 over one turn);
- voxel reachability with dexterity: per voxel centre, the share of K approach directions (TCP z
  axis on a Fibonacci sphere) for which some analytic IK solution is within limits and collision
  free in the scene (wheelchair + user);
- per-ADL TCP paths of the planned (verified) trajectories, their X/Y/Z extents (max - min, cm)
  against the seed's reach table, the combined extents, joint torques over time with the limits,
  and the mechanical energy per ADL;
- door passage: the width of wheelchair + user + arm with the arm in its narrowest collision-free
  configuration (random search over joint space, then a batched hill climb), against a 32 in
  (813 mm) clear door opening.

``extents.json`` holds every number the figures show.
"""

from __future__ import annotations

import html
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from collision_models.arm import load_arm_shapes
from collision_models.geometry import outline
from collision_models.spec import rotation_z_to
from core.arm import HOME
from core.errors import InvalidInput
from planner.adl_catalog import ADL_CATALOG
from planner.api import Planner
from planner.wire import jsonable

from .paper_comparison import PAPER_COMBINED_REACH_CM as PAPER_COMBINED_CM

DOOR_CLEAR_M = 0.813  # 32 in clear opening (ADA)
_COLORS = {"wheelchair": "#7f7f7f", "user": "#e3a06b", "environment": "#5b8fd6", "arm": "#c0392b"}
JOINT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")


@dataclass(frozen=True)
class WorkspaceOptions:
    samples: int = 20000
    voxel_m: float = 0.10
    orientations: int = 14
    seed: int = 1
    adls: tuple[str, ...] | None = None  # None: all eleven
    stow_samples: int = 20000
    scene: str = "default"
    bounds_w: tuple[tuple[float, float], ...] = ((-0.5, 1.2), (-1.3, 0.6), (0.0, 1.7))  # wheelchair frame
    door_clear_m: float = DOOR_CLEAR_M


# ---------------------------------------------------------------------------------------------
# geometry helpers
# ---------------------------------------------------------------------------------------------

def sample_joints(robot, n: int, rng: np.random.Generator) -> np.ndarray:
    lo, hi = np.asarray(robot.limits.lower, float), np.asarray(robot.limits.upper, float)
    lo, hi = np.maximum(lo, -math.pi), np.minimum(hi, math.pi)  # J1/J4/J6: one turn is enough
    return rng.uniform(lo, hi, size=(n, 6))


def arm_capsules_w(kin, scene, Q: np.ndarray):
    """Arm collision capsules (collision_models/arm.yaml) in the wheelchair frame: A, B (N, C, 3), radii (C,)."""
    shapes = load_arm_shapes()
    F = kin.link_frames_batch(np.atleast_2d(Q))  # (N, 7, 4, 4): link1..6, tcp (base frame)
    n = F.shape[0]
    M = scene.mount
    A = np.empty((n, len(shapes), 3))
    B = np.empty((n, len(shapes), 3))
    for c, s in enumerate(shapes):
        if s.parent == "link_base":
            T = np.broadcast_to(np.eye(4), (n, 4, 4))
        else:
            T = F[:, int(s.parent[4:]) - 1]
        Tw = M @ T
        A[:, c] = np.einsum("nij,j->ni", Tw[:, :3, :3], np.asarray(s.a)) + Tw[:, :3, 3]
        B[:, c] = np.einsum("nij,j->ni", Tw[:, :3, :3], np.asarray(s.b)) + Tw[:, :3, 3]
    return A, B, np.array([s.radius for s in shapes])


def body_outlines_w(scene, groups=("wheelchair", "user")) -> list[tuple[str, str, np.ndarray]]:
    return [(b.group, b.name, outline(b.shape, b.size, scene.mount @ b.T)) for b in scene.bodies
            if b.group in groups and b.name != "floor"]


def chair_extent_w(scene, with_mount: bool = True) -> np.ndarray:
    """(3, 2) min/max of the wheelchair and the seated user (and the arm's mount column), wheelchair frame."""
    P = np.concatenate([p for _, name, p in body_outlines_w(scene) if with_mount or not name.startswith("mount")])
    return np.stack([P.min(axis=0), P.max(axis=0)], axis=1)


def arm_extent_w(kin, scene, Q) -> tuple[np.ndarray, np.ndarray]:
    """Per configuration min (N, 3) and max (N, 3) of the arm's capsules, wheelchair frame."""
    A, B, r = arm_capsules_w(kin, scene, Q)
    lo = np.minimum(A, B) - r[None, :, None]
    hi = np.maximum(A, B) + r[None, :, None]
    return lo.min(axis=1), hi.max(axis=1)


def fibonacci_directions(k: int) -> np.ndarray:
    i = np.arange(k) + 0.5
    phi = np.arccos(1 - 2 * i / k)
    theta = math.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], axis=1)


# ---------------------------------------------------------------------------------------------
# analyses
# ---------------------------------------------------------------------------------------------

def reachable_workspace(planner, checker, n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    Q = sample_joints(planner.robot, n, rng)
    valid = np.asarray(checker.states_valid(Q), bool)
    T = planner.kin.tcp_batch(Q[valid])
    Pw = (checker.scene.mount @ T)[:, :3, 3]
    return {"n_samples": n, "n_valid": int(valid.sum()), "points_w": Pw,
            "bounds_w": [[float(Pw[:, i].min()), float(Pw[:, i].max())] for i in range(3)] if len(Pw) else None}


def reachability_map(planner, checker, voxel: float, k: int, bounds_w, reach_points_w: np.ndarray | None = None) -> dict:
    """Dexterity per voxel: share of ``k`` approach directions with a valid IK solution."""
    scene = checker.scene
    axes = [np.arange(lo + voxel / 2, hi, voxel) for lo, hi in bounds_w]
    C = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    # Prune voxels the TCP cannot reach whatever the orientation (beyond the sampled reach sphere).
    shoulder_w = (scene.mount @ np.array([0.0, 0.0, float(planner.robot.dh[0].d), 1.0]))[:3]
    if reach_points_w is not None and len(reach_points_w):
        rmax = float(np.linalg.norm(reach_points_w - shoulder_w, axis=1).max()) + voxel
    else:
        rmax = 1.0
    keep = np.linalg.norm(C - shoulder_w, axis=1) <= rmax
    dirs = fibonacci_directions(k)
    Rs = [rotation_z_to(d) for d in dirs]
    dex = np.zeros(len(C))
    ik = planner.iksolver
    for vi in np.flatnonzero(keep):
        Qs, owner = [], []
        for oi, R in enumerate(Rs):
            Tw = np.eye(4)
            Tw[:3, :3] = R
            Tw[:3, 3] = C[vi]
            res = ik.solve_all(ik.tcp_to_flange(scene.to_base(Tw)))
            if res.ok:
                for s in res.solutions:
                    Qs.append(s.q)
                    owner.append(oi)
        if not Qs:
            continue
        valid = np.asarray(checker.states_valid(np.array(Qs)), bool)
        dex[vi] = len({o for o, v in zip(owner, valid) if v}) / k
    return {"centers_w": C, "dexterity": dex, "axes": axes, "voxel_m": voxel, "orientations": k,
            "n_voxels": int(len(C)), "n_tested": int(keep.sum()), "n_reachable": int((dex > 0).sum()),
            "mean_dexterity_reachable": float(dex[dex > 0].mean()) if (dex > 0).any() else 0.0}


def plan_adls(planner, adls, seed: int) -> list[dict]:
    out = []
    for aid in adls:
        task = ADL_CATALOG[aid]
        t0 = time.perf_counter()
        res = planner.plan({"adl": aid, "seed": seed})
        entry: dict[str, Any] = {"id": aid, "table1_no": task.table1_no, "title": task.title, "paper_verdict": task.paper_verdict,
                                 "paper_reach_cm": list(task.paper_reach_cm) if task.paper_reach_cm else None,
                                 "feasible": bool(res.ok), "reason": res.reason, "planning_s": round(time.perf_counter() - t0, 3)}
        if not res.ok:
            entry["detail"] = res.error.get("message", "")
            out.append(entry)
            continue
        scene = planner.pipeline(task.scene).checker.scene
        T = planner.kin.tcp_batch(res.stream.q)
        P = (scene.mount @ T)[:, :3, 3]
        s = res.summary()
        ext = (P.max(axis=0) - P.min(axis=0)) * 100
        entry.update(path_w=P, t=np.asarray(res.stream.t), tau=np.asarray(res.tau), extent_cm=[round(float(v), 2) for v in ext],
                     min_w=[round(float(v), 4) for v in P.min(axis=0)], max_w=[round(float(v), 4) for v in P.max(axis=0)],
                     start_w=[round(float(v), 4) for v in P[0]], duration_s=s["duration_s"], energy_j=s["energy_j"],
                     peak_torque_nm=s["peak_torque_nm"], min_clearance_m=s["min_clearance_m"],
                     segments=[(g["label"], g["duration_s"]) for g in s["segments"]])
        if task.paper_reach_cm:
            entry["extent_minus_paper_cm"] = [round(a - b, 2) for a, b in zip(entry["extent_cm"], task.paper_reach_cm)]
        out.append(entry)
    return out


def stow_search(planner, checker, n: int, seed: int, rounds: int = 120, batch: int = 48, starts: int = 6) -> dict:
    """The collision-free configuration that minimizes the lateral (y) width of chair + user + arm."""
    scene = checker.scene
    kin = planner.kin
    chair = chair_extent_w(scene)
    lo_lim, hi_lim = np.asarray(planner.robot.limits.lower), np.asarray(planner.robot.limits.upper)

    def width(Q):
        lo, hi = arm_extent_w(kin, scene, Q)
        return np.maximum(hi[:, 1], chair[1, 1]) - np.minimum(lo[:, 1], chair[1, 0])

    rng = np.random.default_rng(seed)
    Q = np.vstack([np.array(HOME)[None], sample_joints(planner.robot, n, rng)])
    valid = np.asarray(checker.states_valid(Q), bool)
    Qv = Q[valid]
    if not len(Qv):
        return {"ok": False}
    w = width(Qv)
    order = np.argsort(w)[:starts]
    best_q, best_w = Qv[order[0]], float(w[order[0]])
    for q in Qv[order]:
        cur, cw = q.copy(), float(width(q[None])[0])
        step = 0.3
        for _ in range(rounds):
            cand = np.clip(cur + rng.normal(0, step, size=(batch, 6)), lo_lim, hi_lim)
            cw_all = width(cand)
            better = cw_all < cw - 1e-6
            if better.any():
                idx = np.flatnonzero(better)[np.argsort(cw_all[better])]
                ok = np.asarray(checker.states_valid(cand[idx]), bool)
                if ok.any():
                    j = idx[np.argmax(ok)]
                    cur, cw = cand[j], float(cw_all[j])
                    continue
            step = max(0.01, step * 0.85)
        if cw < best_w:
            best_q, best_w = cur, cw
    home = np.array(HOME)
    lo, hi = arm_extent_w(kin, scene, np.array([best_q, home]))
    rep = checker.check(best_q)
    chair_w = float(chair[1, 1] - chair[1, 0])
    bare = chair_extent_w(scene, with_mount=False)  # the wheelchair and user alone

    def protrusion(k):
        return float(max(0.0, chair[1, 0] - lo[k, 1]) + max(0.0, hi[k, 1] - chair[1, 1]))

    return {"ok": True, "q": [round(float(v), 5) for v in best_q], "total_width_m": round(best_w, 4),
            "chair_width_m": round(chair_w, 4), "arm_protrusion_m": round(protrusion(0), 4),
            "wheelchair_width_m": round(float(bare[1, 1] - bare[1, 0]), 4),
            "protrusion_beyond_wheelchair_m": round(best_w - float(bare[1, 1] - bare[1, 0]), 4),
            "arm_y_range_m": [round(float(lo[0, 1]), 4), round(float(hi[0, 1]), 4)],
            "chair_y_range_m": [round(float(chair[1, 0]), 4), round(float(chair[1, 1]), 4)],
            "arm_x_range_m": [round(float(lo[0, 0]), 4), round(float(hi[0, 0]), 4)],
            "chair_x_range_m": [round(float(chair[0, 0]), 4), round(float(chair[0, 1]), 4)],
            "min_clearance_m": round(float(rep.min_clearance_m), 4), "closest": list(rep.closest),
            "home_width_m": round(float(max(hi[1, 1], chair[1, 1]) - min(lo[1, 1], chair[1, 0])), 4),
            "home_protrusion_m": round(protrusion(1), 4), "n_samples": int(n), "n_valid": int(valid.sum())}


# ---------------------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_bodies(ax, scene, i: int, j: int, q=None, kin=None, alpha=0.3):
    from scipy.spatial import ConvexHull

    items = [(g, p) for g, _, p in body_outlines_w(scene)]
    if q is not None:
        A, B, r = arm_capsules_w(kin, scene, np.asarray(q)[None])
        for c in range(len(r)):
            L = np.linalg.norm(B[0, c] - A[0, c])
            T = np.eye(4)
            T[:3, 3] = (A[0, c] + B[0, c]) / 2
            if L > 1e-9:
                T[:3, :3] = rotation_z_to(B[0, c] - A[0, c])
            items.append(("arm", outline("capsule", (r[c], L), T)))
    for g, P in items:
        P2 = P[:, [i, j]]
        try:
            P2 = P2[ConvexHull(P2).vertices]
        except Exception:  # noqa: BLE001 - degenerate outline
            pass
        ax.fill(P2[:, 0], P2[:, 1], color=_COLORS[g], alpha=alpha if g != "arm" else 0.7, edgecolor=_COLORS[g], linewidth=0.6)


_VIEWS = (("lateral view from the right (x forward, z up)", 0, 2), ("top view (x forward, y left)", 0, 1))


def fig_reachable(path, scene, ws: dict) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.6), layout="constrained")
    P = ws["points_w"]
    cell = 0.05
    for ax, (title, i, j) in zip(axes, _VIEWS):
        # density of reachable TCP positions per 5 cm cell (projected): legible where single dots are not
        ei = np.arange(P[:, i].min() - cell, P[:, i].max() + 2 * cell, cell)
        ej = np.arange(P[:, j].min() - cell, P[:, j].max() + 2 * cell, cell)
        *_, m = ax.hist2d(P[:, i], P[:, j], bins=(ei, ej), cmap="Reds", cmin=1, vmin=0)
        draw_bodies(ax, scene, i, j, alpha=0.35)
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]" if j == 2 else "y [m]")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    fig.colorbar(m, ax=axes, shrink=0.8, label="reachable TCP samples per 5 cm cell (projected)")
    fig.suptitle(f"reachable TCP workspace: {ws['n_valid']} collision-free of {ws['n_samples']} joint-space samples")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_dexterity(path, scene, vm: dict) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.6), layout="constrained")
    ax_ = vm["axes"]
    D = vm["dexterity"].reshape(len(ax_[0]), len(ax_[1]), len(ax_[2]))
    v = vm["voxel_m"]
    for ax, (title, i, j), proj in zip(axes, _VIEWS, (1, 2)):
        img = D.max(axis=proj)  # best dexterity along the viewing direction
        xi, xj = ax_[i], ax_[j]
        m = ax.pcolormesh(np.append(xi - v / 2, xi[-1] + v / 2), np.append(xj - v / 2, xj[-1] + v / 2), img.T,
                          cmap="viridis", vmin=0, vmax=1, shading="flat", alpha=0.85)
        draw_bodies(ax, scene, i, j, alpha=0.45)
        ax.set_title(title + "\nmax over the viewing direction")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]" if j == 2 else "y [m]")
        ax.set_aspect("equal")
    fig.colorbar(m, ax=axes, label=f"dexterity: share of {vm['orientations']} approach directions reachable collision-free")
    fig.suptitle(f"voxel reachability ({vm['voxel_m'] * 100:.0f} cm voxels; {vm['n_reachable']} reachable, "
                 f"mean dexterity {vm['mean_dexterity_reachable']:.2f})")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_adl_paths_3d(path, adls: list[dict]) -> None:
    plt = _plt()
    ok = [a for a in adls if a["feasible"]]
    n = max(1, len(ok))
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig = plt.figure(figsize=(5 * cols, 4.2 * rows))
    for k, a in enumerate(ok):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        P = a["path_w"]
        ax.plot(P[:, 0], P[:, 1], P[:, 2], color="#c0392b", linewidth=1.5)
        ax.scatter(*P[0], color="green", s=30, label="start")
        ax.scatter(*P[-1], color="black", s=30, label="end")
        ax.set_title(f"{a['table1_no']}. {a['id']}\nextent {a['extent_cm'][0]:.0f} / {a['extent_cm'][1]:.0f} / {a['extent_cm'][2]:.0f} cm",
                     fontsize=9)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        if k == 0:
            ax.legend(fontsize=7)
    if not ok:
        fig.text(0.5, 0.5, "no ADL planned", ha="center")
    fig.suptitle("TCP paths of the planned ADLs (wheelchair frame; seed Figure 4)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_adl_views(path, scene, adls: list[dict], kin=None) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    for ax, (title, i, j) in zip(axes, _VIEWS):
        draw_bodies(ax, scene, i, j, q=HOME, kin=kin)
        for k, a in enumerate(x for x in adls if x["feasible"]):
            P = a["path_w"]
            ax.plot(P[:, i], P[:, j], linewidth=1.4, label=a["id"], color=f"C{k}")
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]" if j == 2 else "y [m]")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    axes[1].legend(fontsize=7, loc="best")
    fig.suptitle("TCP paths of the planned ADLs with the wheelchair, user and arm at HOME (seed Figures 6-7)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_extents(path, adls: list[dict], combined: dict) -> None:
    plt = _plt()
    rows = [a for a in adls if a.get("paper_reach_cm") or a["feasible"]]
    labels = [a["id"] for a in rows] + ["combined"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5), sharey=False)
    x = np.arange(len(labels))
    for d, ax in enumerate(axes):
        ours = [a["extent_cm"][d] if a["feasible"] else np.nan for a in rows] + [combined["extent_cm"][d] if combined["extent_cm"] else np.nan]
        paper = [a["paper_reach_cm"][d] if a.get("paper_reach_cm") else np.nan for a in rows] + [combined["paper_cm"][d]]
        ax.bar(x - 0.2, ours, 0.4, label="ours (planned)", color="#c0392b")
        ax.bar(x + 0.2, paper, 0.4, label="seed (taught)", color="#7f7f7f")
        ax.set_xticks(x, labels, rotation=60, ha="right", fontsize=8)
        ax.set_title(f"{'XYZ'[d]} extent [cm]")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].legend()
    fig.suptitle("TCP motion extents per ADL (max - min, wheelchair frame) vs the seed's reach table")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_torques(path, adls: list[dict], limits) -> None:
    plt = _plt()
    ok = [a for a in adls if a["feasible"]]
    n = max(1, len(ok))
    cols = min(3, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False)
    lim = np.asarray(limits.torque)
    for k, a in enumerate(ok):
        ax = axes[k // cols][k % cols]
        tau, t = a["tau"], a["t"][: len(a["tau"])]
        for jj in range(6):
            ax.plot(t, tau[:, jj], color=JOINT_COLORS[jj], linewidth=1.1, label=f"J{jj + 1}")
        for L, ls in ((lim[1], "--"), (lim[2], ":")):
            ax.axhline(L, color="k", linestyle=ls, linewidth=0.8)
            ax.axhline(-L, color="k", linestyle=ls, linewidth=0.8)
        jmax = int(np.argmax(np.abs(tau).max(axis=0)))
        ax.set_title(f"{a['table1_no']}. {a['id']}: peak J{jmax + 1} {np.abs(tau[:, jmax]).max():.1f} N m", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("torque [N m]")
        ax.grid(True, alpha=0.3)
        if k == 0:
            ax.legend(fontsize=7, ncol=3)
    for k in range(len(ok), rows * cols):
        axes[k // cols][k % cols].axis("off")
    fig.suptitle(f"joint torques over time per ADL (seed Figure 5); limits J1-J2 {lim[1]:.0f} N m (dashed), J3-J5 {lim[2]:.0f} N m (dotted)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_energy(path, adls: list[dict]) -> None:
    plt = _plt()
    ok = [a for a in adls if a["feasible"]]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.bar([a["id"] for a in ok], [a["energy_j"] for a in ok], color="#2c7fb8")
    for k, a in enumerate(ok):
        ax.text(k, a["energy_j"], f"{a['energy_j']:.1f} J\n{a['duration_s']:.1f} s", ha="center", va="bottom", fontsize=8)
    ax.set_ylabel("mechanical energy  ∫ Σ|τ q̇| dt  [J]")
    ax.set_title("energy per planned ADL")
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_door(path, scene, kin, stow: dict, door_clear_m: float) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5))
    for ax, (q, name) in zip(axes, ((HOME, "HOME (planning start)"), (stow["q"], "best stow pose (search)"))):
        draw_bodies(ax, scene, 1, 2, q=q, kin=kin)
        lo, hi = arm_extent_w(kin, scene, np.asarray(q)[None])
        ylo, yhi = min(lo[0, 1], stow["chair_y_range_m"][0]), max(hi[0, 1], stow["chair_y_range_m"][1])
        mid = (ylo + yhi) / 2
        for s in (-1, 1):
            e = mid + s * door_clear_m / 2
            ax.add_patch(plt.Rectangle((e if s > 0 else e - 0.1, 0), 0.1, 2.0, color="#555555", alpha=0.6))
        ax.annotate("", (ylo, 1.85), (yhi, 1.85), arrowprops=dict(arrowstyle="<->"))
        w = yhi - ylo
        ax.text(mid, 1.9, f"width {w * 1000:.0f} mm vs door {door_clear_m * 1000:.0f} mm: "
                + ("fits" if w <= door_clear_m else f"{(w - door_clear_m) * 1000:.0f} mm too wide"), ha="center", fontsize=9)
        ax.set_title(f"front view, {name}")
        ax.set_xlabel("y [m] (left +)")
        ax.set_ylabel("z [m]")
        ax.invert_xaxis()  # seen from the front: the user's left on the right of the picture
        ax.set_aspect("equal")
        ax.set_ylim(0, 2.05)
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"door passage: wheelchair + user + arm vs a 32 in ({door_clear_m * 1000:.0f} mm) clear opening; "
                 f"mount + arm protrude {stow['protrusion_beyond_wheelchair_m'] * 1000:.0f} mm beyond the bare wheelchair in the narrowest collision-free pose")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# the report
# ---------------------------------------------------------------------------------------------

def combined_extents(adls: list[dict]) -> dict:
    ok = [a for a in adls if a["feasible"]]
    if not ok:
        return {"extent_cm": None, "paper_cm": list(PAPER_COMBINED_CM), "adls": []}
    P = np.concatenate([a["path_w"] for a in ok])
    ext = (P.max(axis=0) - P.min(axis=0)) * 100
    return {"extent_cm": [round(float(v), 2) for v in ext], "min_w": [round(float(v), 4) for v in P.min(axis=0)],
            "max_w": [round(float(v), 4) for v in P.max(axis=0)], "paper_cm": list(PAPER_COMBINED_CM),
            "adls": [a["id"] for a in ok]}


def workspace_report(out_dir, opts: WorkspaceOptions | None = None, progress: bool = False, planner=None) -> dict:
    """Compute everything, write the figures, ``report.html`` and ``extents.json`` to ``out_dir``."""
    opts = opts or WorkspaceOptions()
    adls = list(opts.adls) if opts.adls is not None else list(ADL_CATALOG)
    for a in adls:
        if a not in ADL_CATALOG:
            raise InvalidInput(f"unknown ADL {a!r}; choose from {list(ADL_CATALOG)}", code="unknown_adl", field="adls")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    planner = planner or Planner(scene=opts.scene)
    checker = planner.pipeline(opts.scene).checker
    scene = checker.scene
    timings: dict[str, float] = {}
    status = _Status(progress)

    def phase(name):
        timings[name] = time.perf_counter()
        status.update(name)

    phase("joint-space sampling")
    ws = reachable_workspace(planner, checker, opts.samples, opts.seed)
    phase("voxel dexterity map")
    vm = reachability_map(planner, checker, opts.voxel_m, opts.orientations, opts.bounds_w, ws["points_w"])
    phase("planning the ADLs")
    plans = plan_adls(planner, adls, opts.seed)
    phase("stow-pose search")
    stow = stow_search(planner, checker, opts.stow_samples, opts.seed)
    phase("figures")
    combined = combined_extents(plans)
    figs = {
        "workspace_reachable.png": lambda p: fig_reachable(p, scene, ws),
        "workspace_dexterity.png": lambda p: fig_dexterity(p, scene, vm),
        "workspace_adl_paths.png": lambda p: fig_adl_paths_3d(p, plans),
        "workspace_adl_views.png": lambda p: fig_adl_views(p, scene, plans, planner.kin),
        "workspace_extents.png": lambda p: fig_extents(p, plans, combined),
        "workspace_torques.png": lambda p: fig_torques(p, plans, planner.robot.limits),
        "workspace_energy.png": lambda p: fig_energy(p, plans),
    }
    if stow.get("ok"):
        figs["workspace_door.png"] = lambda p: fig_door(p, scene, planner.kin, stow, opts.door_clear_m)
    written = []
    for name, fn in figs.items():
        fn(str(out / name))
        written.append(str(out / name))
    status.close()
    t_end = time.perf_counter()
    names = list(timings)
    phase_s = {n: round((timings[names[k + 1]] if k + 1 < len(names) else t_end) - timings[n], 3) for k, n in enumerate(names)}

    door = {"door_clear_m": opts.door_clear_m, **{k: v for k, v in stow.items() if k != "ok"}}
    if stow.get("ok"):
        door["margin_m"] = round(opts.door_clear_m - stow["total_width_m"], 4)
        door["fits"] = bool(stow["total_width_m"] <= opts.door_clear_m)
        door["protrudes_beyond_door_m"] = round(max(0.0, stow["total_width_m"] - opts.door_clear_m), 4)
    dex = vm["dexterity"]
    extents = {
        "frame": "wheelchair", "scene": scene.name, "options": {k: v for k, v in asdict(opts).items()},
        "adls": [{k: v for k, v in a.items() if k not in ("path_w", "t", "tau")} for a in plans],
        "combined": combined,
        "workspace": {k: v for k, v in ws.items() if k != "points_w"},
        "reachability": {"voxel_m": vm["voxel_m"], "orientations": vm["orientations"], "n_voxels": vm["n_voxels"],
                         "n_tested": vm["n_tested"], "n_reachable": vm["n_reachable"],
                         "mean_dexterity_reachable": round(vm["mean_dexterity_reachable"], 4),
                         "share_dexterity_ge_0_5": round(float((dex >= 0.5).sum() / max(1, (dex > 0).sum())), 4),
                         "best_voxels": [{"center_w": [round(float(x), 3) for x in vm["centers_w"][i]], "dexterity": round(float(dex[i]), 3)}
                                         for i in np.argsort(-dex)[:10] if dex[i] > 0]},
        "door": door, "timing_s": phase_s,
        "figures": [Path(p).name for p in written],
    }
    (out / "extents.json").write_text(json.dumps(jsonable(extents), indent=1, allow_nan=False))
    report = out / "report.html"
    report.write_text(_html(extents))
    return {"ok": True, "out": str(out), "report": str(report), "extents": str(out / "extents.json"),
            "figures": written, "combined": combined, "door": door,
            "adls": [{k: a.get(k) for k in ("id", "feasible", "reason", "extent_cm", "paper_reach_cm", "energy_j")} for a in plans],
            "reachability": extents["reachability"], "timing_s": phase_s}


def _html(e: dict) -> str:
    esc = html.escape
    rows = []
    for a in e["adls"]:
        ours = " / ".join(f"{v:.1f}" for v in a["extent_cm"]) if a.get("extent_cm") else "-"
        paper = " / ".join(f"{v:.1f}" for v in a["paper_reach_cm"]) if a.get("paper_reach_cm") else "-"
        rows.append(f"<tr><td>{a['table1_no']}</td><td>{esc(a['id'])}</td><td>{esc(a['paper_verdict'])}</td>"
                    f"<td class={'ok' if a['feasible'] else 'bad'}>{'feasible' if a['feasible'] else esc(a['reason'])}</td>"
                    f"<td>{ours}</td><td>{paper}</td><td>{a.get('energy_j', 0) or 0:.1f}</td>"
                    f"<td>{esc(str(a.get('detail', '')))[:200]}</td></tr>")
    c = e["combined"]
    d = e["door"]
    r = e["reachability"]
    figs = "".join(f"<figure><img src='{esc(f)}' alt='{esc(f)}'><figcaption>{esc(f)}</figcaption></figure>" for f in e["figures"])
    door = (f"<p>Narrowest collision-free configuration found: total width <b>{d['total_width_m'] * 1000:.0f} mm</b> "
            f"(wheelchair + user alone {d['wheelchair_width_m'] * 1000:.0f} mm; the mount and arm add {d['protrusion_beyond_wheelchair_m'] * 1000:.0f} mm, "
            f"of which the arm beyond its mount column {d['arm_protrusion_m'] * 1000:.0f} mm) against a "
            f"{d['door_clear_m'] * 1000:.0f} mm clear opening: <b>{'fits' if d['fits'] else 'protrudes by ' + format(d['protrudes_beyond_door_m'] * 1000, '.0f') + ' mm'}</b>. "
            f"At HOME the width is {d['home_width_m'] * 1000:.0f} mm. Stow pose q = {d['q']} rad.</p>") if "total_width_m" in d else "<p>no stow pose found</p>"
    comb = " / ".join(f"{v:.1f}" for v in c["extent_cm"]) if c.get("extent_cm") else "-"
    return f"""<!doctype html><html><head><meta charset='utf-8'><title>adl-motion workspace report</title>
<style>body{{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}} table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 6px;font-size:13px}} .ok{{color:#1a7f37}} .bad{{color:#b42318}}
img{{max-width:100%;border:1px solid #ddd}} figure{{margin:1em 0}}</style></head><body>
<h1>Workspace of the wheelchair-mounted xArm6</h1>
<p>Scene <code>{esc(e['scene'])}</code>, frame <code>wheelchair</code> (x forward, y left, z up, floor level).
Reachable workspace from {e['workspace']['n_valid']} collision-free of {e['workspace']['n_samples']} joint-space samples;
voxel map: {r['n_reachable']} of {r['n_tested']} tested {r['voxel_m'] * 100:.0f} cm voxels reachable in some of {r['orientations']} approach directions,
mean dexterity {r['mean_dexterity_reachable']:.2f}.</p>
<h2>ADLs: verdicts and TCP extents (X / Y / Z, cm) vs the seed's reach table</h2>
<table><tr><th>#</th><th>ADL</th><th>seed</th><th>ours</th><th>our extent</th><th>seed extent</th><th>energy [J]</th><th>detail</th></tr>
{''.join(rows)}
<tr><td></td><td><b>combined</b></td><td></td><td></td><td>{comb}</td><td>{' / '.join(f'{v:.1f}' for v in c['paper_cm'])}</td><td></td><td>{esc(', '.join(c['adls']))}</td></tr></table>
<h2>Door passage</h2>{door}
<h2>Figures</h2>{figs}
<p>Numbers: <a href='extents.json'>extents.json</a>. Phases (s): {esc(json.dumps(e['timing_s']))}</p>
</body></html>"""


class _Status:
    """Progress on stderr: a spinner on a terminal, otherwise (piped, CI) a line per step with elapsed time."""

    def __init__(self, enabled: bool, label: str = "workspace"):
        self.s = self.console = None
        self.label = label
        self.t0 = time.monotonic()
        if enabled:
            from rich.console import Console

            self.console = Console(stderr=True)
            if self.console.is_terminal:
                self.s = self.console.status(label)
                self.s.start()

    def update(self, text: str) -> None:
        if self.s is not None:
            self.s.update(f"{self.label}: {text}")
        elif self.console is not None:
            self.console.print(f"{self.label}: {text} ({time.monotonic() - self.t0:.0f} s)", highlight=False, markup=False)

    def close(self) -> None:
        if self.s is not None:
            self.s.stop()


__all__ = ["WorkspaceOptions", "workspace_report", "reachable_workspace", "reachability_map", "plan_adls", "stow_search",
           "arm_extent_w", "chair_extent_w", "combined_extents", "draw_bodies", "DOOR_CLEAR_M"]
