"""The seed's analyses reproduced: per-ADL motion extents, peak joint torques, energy (issue 4 §8).

``compare()`` plans the six ADLs the paper achieved and returns the figures beside the paper's;
``write_markdown()`` renders docs/PAPER_COMPARISON.md from them.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from planner.adl_catalog import FEASIBLE_IN_PAPER, get_task
from planner.api import Planner
from planner.dynamics import Dynamics
from planner.robot_model import Tool

PAPER_PEAK_TORQUE = {"joint": 2, "value_nm": 24.35, "adl": "ground_pick"}
PAPER_COMBINED_REACH_CM = (60.10, 43.96, 86.63)  # seed section 4 (its list gives 87.63 cm for the oven door)
AXES = ("X", "Y", "Z")
DIFFERENCE_CM = 5.0  # a task-part extent further than this from the paper's is explained (EXPLANATIONS)

# Why an extent of the task part (the motion without the transit from HOME) differs from the paper's
# by more than DIFFERENCE_CM, keyed (ADL, axis, "less" | "more" = ours against the paper's). The
# paper gives the ranges only, not where its taught motions started and ended: what it covered is
# inferred from the ranges. A difference without an entry is reported as unexplained.
EXPLANATIONS: dict[tuple[str, str, str], str] = {
    ("ground_pick", "X", "less"): "the bottle stands beside the footrest as far ahead of the arm as the hand-over point, "
                                  "so the pick and the hand-over differ in height, not in reach; the paper's 56 cm "
                                  "forward range, in one vertical plane, means its object lay about half a metre further "
                                  "out than where its motion started or ended",
    ("ground_pick", "Y", "more"): "the paper's motion stayed in one vertical plane (0.04 cm); ours turns J1 from the bottle, "
                                  "beside the footrest clear of the user's feet, to the hand-over point in front of the "
                                  "user's right hand",
    ("ground_pick", "Z", "more"): "ours raises the bottle from the floor (grasped 0.20 m high) to the hand-over 1.08 m high, "
                                  "30 cm above the user's hand; the paper's 51 cm of height, from a floor pick, ends about "
                                  "at armrest height, below the user's hand",
    ("table_pick", "X", "less"): "ours picks and sets the cup down at nearly the same distance ahead: only the 10 cm approach "
                                 "and the 10 cm back-away move along x; the paper's 47 cm is a reach out to the table and "
                                 "back, which in ours is the transit from HOME (left out here)",
    ("table_pick", "Y", "less"): "ours carries the cup 30 cm to the left, from in front of the user's right hand to in "
                                 "front of the body's centre; the paper's motion also moved sideways to or from its start",
    ("table_pick", "Z", "less"): "ours lifts the cup 5 cm and carries it level just above the table "
                                 "top; the paper's 62 cm means its hand rose and fell well above or below the table top, "
                                 "to or from where its motion started",
    ("shelf_pick", "X", "less"): "our shelf runs along the chair's right side: the approach and the back-out are sideways "
                                 "(y) and the hand-over is only 10 cm further ahead than the item; the paper's 40 cm "
                                 "forward range fits a shelf ahead of the arm",
    ("shelf_pick", "Y", "more"): "ours comes in sideways to the side shelf (10 cm), backs out (12 cm) and crosses to the "
                                 "hand-over in front of the user's right hand; a shelf ahead of the arm, as the paper's X "
                                 "suggests, needs less sideways travel",
    ("shelf_pick", "Z", "less"): "ours stays between the upper shelf (item grasped 1.27 m high) and the hand-over 1.08 m "
                                 "high; the paper's 70 cm means its motion started or ended about 0.7 m below the shelf, "
                                 "near the armrest or the lap",
    ("pen_draw", "X", "less"): "on our vertical board the pen moves in the board's plane (y-z) and only approaches and "
                               "leaves it by 5 cm; the paper's 48 cm includes reaching out to the surface and back",
    ("pen_draw", "Z", "less"): "our rectangle is 25 cm high; the paper's 84 cm, more than any drawing, includes bringing "
                               "the pen from where its motion started (the transit ours leaves out)",
    ("door_open", "X", "less"): "our chair is parked parallel to the oven, beside its door, as a wheelchair user parks at "
                                "a drop-down door (scene kitchen): the door turns about a hinge along x, so the hand "
                                "holding the handle moves in the y-z plane only; the paper's 46 cm forward range fits an "
                                "oven or refrigerator approached head-on, the door swinging toward the arm",
    ("door_open", "Z", "less"): "our oven door is 0.50 m tall, its handle 0.44 m from the hinge: the 70 deg drop lowers it "
                                "34 cm (and brings it 38 cm toward the chair, the Y the paper also has). The paper's "
                                "87.63 cm is more than any drop of a door this size (a 0.5 m door through 90 deg lowers "
                                "its handle 50 cm), so it includes moving to or from where its motion started, which "
                                "ours leaves out as the transit from HOME",
    ("closet_hanger", "X", "less"): "our rail runs beside the chair: the hanger is reached sideways and the hand-over is "
                                    "5 cm further ahead; the paper's 60 cm forward range (its largest X) fits a closet "
                                    "ahead of the arm",
    ("closet_hanger", "Y", "less"): "ours moves 10 cm in to the hanger, 15 cm back out and across to the hand-over; the "
                                    "paper's 8 cm more of sideways travel fits a deeper closet or a start further aside",
    ("closet_hanger", "Z", "less"): "ours goes from the rail (neck grasped 1.25 m high, lifted 8 cm off the rail) down to the "
                                    "hand-over 1.08 m high; the paper's 72 cm means its motion started or ended about 0.6 m "
                                    "below the rail",
}


@dataclass(frozen=True)
class AdlFigures:
    id: str
    ok: bool
    reason: str
    extents_cm: tuple[float, float, float] | None
    paper_cm: tuple[float, float, float] | None
    peak_torque_nm: tuple[float, ...] | None
    energy_j: float | None
    duration_s: float | None
    payload_kg: float | None
    bare_arm_peak_torque_nm: tuple[float, ...] | None = None  # the same motion, arm alone (Table 4 masses only)
    task_extents_cm: tuple[float, float, float] | None = None  # without the transit from HOME (the first segment)
    task_segments: tuple[tuple[str, tuple[float, float, float]], ...] = ()  # (label, extents cm) of the task part


@dataclass(frozen=True)
class ExtentDifference:
    """A task-part extent more than DIFFERENCE_CM from the paper's, with what sets ours and why."""

    adl: str
    axis: str
    ours_cm: float
    paper_cm: float
    set_by: tuple[tuple[str, float], ...]  # our task segments moving along this axis, largest first (label, cm)
    explanation: str | None  # EXPLANATIONS' entry; None: not explained

    @property
    def direction(self) -> str:
        return "less" if self.ours_cm < self.paper_cm else "more"


def extent_differences(row: AdlFigures) -> list[ExtentDifference]:
    """The axes on which the task part's extent is more than DIFFERENCE_CM from the paper's."""
    if not row.ok or row.task_extents_cm is None or row.paper_cm is None:
        return []
    out = []
    for k, axis in enumerate(AXES):
        ours, paper = row.task_extents_cm[k], row.paper_cm[k]
        if abs(ours - paper) <= DIFFERENCE_CM:
            continue
        moving = sorted(((label, ext[k]) for label, ext in row.task_segments if ext[k] >= 1.0), key=lambda e: -e[1])
        d = ExtentDifference(row.id, axis, ours, paper, tuple(moving), None)
        out.append(replace(d, explanation=EXPLANATIONS.get((row.id, axis, d.direction))))
    return out


def tcp_extents_cm(kin, Q: np.ndarray) -> tuple[float, float, float]:
    """X/Y/Z ranges (max - min) of the TCP over a joint trajectory, base frame, cm."""
    P = kin.tcp_batch(np.asarray(Q))[:, :3, 3]
    return tuple(float(v) for v in (P.max(axis=0) - P.min(axis=0)) * 100.0)


def compare(planner=None, seed: int = 1) -> list[AdlFigures]:
    planner = planner or Planner()
    out = []
    for adl in FEASIBLE_IN_PAPER:
        task = get_task(adl)
        res = planner.plan({"adl": adl, "seed": seed})
        if not res.ok:
            out.append(AdlFigures(adl, False, res.reason, None, task.paper_reach_cm, None, None, None, None))
            continue
        s = res.summary()
        st = res.stream
        bare = Dynamics(planner.robot.with_tool(Tool.none()), 0.0).inverse_dynamics_batch(st.q, st.qd, st.qdd)
        task_part = res.segments[1:]  # the first segment is the free transit from HOME (catalog tasks start with one)
        out.append(AdlFigures(adl, True, "ok", tcp_extents_cm(planner.kin, st.q), task.paper_reach_cm,
                              tuple(s["peak_torque_nm"]), s["energy_j"], s["duration_s"],
                              max(seg.goal.payload_kg for seg in res.segments), tuple(float(v) for v in np.abs(bare).max(axis=0)),
                              tcp_extents_cm(planner.kin, np.concatenate([seg.stream.q for seg in task_part])),
                              tuple((seg.goal.label, tcp_extents_cm(planner.kin, seg.stream.q)) for seg in task_part)))
    return out


def write_markdown(rows: list[AdlFigures], path) -> None:
    ok = [r for r in rows if r.ok]
    lines = [
        "# Comparison with the seed paper",
        "",
        f"Generated by `adl-motion paper-comparison` on {time.strftime('%Y-%m-%d')} (seed 1, default user p50, default mount).",
        "The paper (Munoz et al., section 4) taught each motion to the arm by hand and reports the X/Y/Z",
        "extent of the end-effector motion and the joint torques computed from it (its Figure 5). We plan",
        "the same six ADLs from the home pose in our scenes (docs/SCENE.md) and report the same figures from",
        "the verified 250 Hz setpoints (TCP = gripper centre, 172 mm beyond the flange; base-frame axes, which",
        "are parallel to the wheelchair's: x forward, y left, z up).",
        "",
        "## Motion extents (cm)",
        "",
        "The task part is the motion without the transit from HOME (every task's first segment, a free move",
        "to the first approach pose): the part the paper's taught motions have in common with ours. The",
        "whole motion, transit included, is given beside it.",
        "",
        "| ADL | X: task / whole / paper | Y: task / whole / paper | Z: task / whole / paper |",
        "| --- | --- | --- | --- |",
    ]
    for r in rows:
        p = r.paper_cm
        if not r.ok:
            lines.append(f"| {r.id} | {r.reason} / - / {p[0]:.2f} | - / - / {p[1]:.2f} | - / - / {p[2]:.2f} |")
            continue
        t, e = r.task_extents_cm, r.extents_cm
        lines.append(f"| {r.id} | " + " | ".join(f"**{t[k]:.1f}** / {e[k]:.1f} / {p[k]:.2f}" for k in range(3)) + " |")
    if ok:
        comb = np.max([r.task_extents_cm for r in ok], axis=0)
        lines += ["", f"Largest task-part extent over the ADLs: ours X {comb[0]:.1f}, Y {comb[1]:.1f}, Z {comb[2]:.1f} cm; "
                      f"paper X {PAPER_COMBINED_REACH_CM[0]}, Y {PAPER_COMBINED_REACH_CM[1]}, Z {PAPER_COMBINED_REACH_CM[2]} cm."]
    diffs = [d for r in rows for d in extent_differences(r)]
    lines += ["", f"### Task-part differences over {DIFFERENCE_CM:g} cm", "",
              "The paper gives the ranges only, not where its taught motions started and ended; what its motion",
              "covered is inferred from them. \"Ours\" names the task segments that move along the axis.", ""]
    for d in diffs:
        moves = ", ".join(f"{label} {cm:.1f}" for label, cm in d.set_by[:3]) or "no segment moves along it"
        why = d.explanation or "not explained yet (add an entry to reports/paper_comparison.py EXPLANATIONS)"
        why = why[0].upper() + why[1:]
        lines.append(f"- **{d.adl} {d.axis}: ours {d.ours_cm:.1f}, paper {d.paper_cm:.2f} cm** (ours: {moves}). {why}.")
    if not diffs:
        lines.append("- none")
    lines += ["", "## Peak joint torques (N·m) and energy", "",
              "| ADL | payload [kg] | J1 | J2 | J3 | J4 | J5 | J6 | max joint | J2, arm alone | energy [J] | duration [s] |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in ok:
        t = r.peak_torque_nm
        lines.append(f"| {r.id} | {r.payload_kg:g} | " + " | ".join(f"{v:.2f}" for v in t)
                     + f" | J{int(np.argmax(t)) + 1} | {r.bare_arm_peak_torque_nm[1]:.2f} | {r.energy_j:.1f} | {r.duration_s:.1f} |")
    if ok:
        j2 = max(ok, key=lambda r: r.peak_torque_nm[1])
        overall = max(ok, key=lambda r: max(r.peak_torque_nm))
        lines += ["", f"Paper: the maximum joint torque is at joint {PAPER_PEAK_TORQUE['joint']}, "
                      f"{PAPER_PEAK_TORQUE['value_nm']} N·m, picking from the ground. Ours: the maximum is at "
                      f"J{int(np.argmax(overall.peak_torque_nm)) + 1}, {max(overall.peak_torque_nm):.2f} N·m ({overall.id}); "
                      f"the largest J2 torque is {j2.peak_torque_nm[1]:.2f} N·m ({j2.id}). \"J2, arm alone\" re-evaluates "
                      "each of our motions (same setpoints) for the bare arm of the paper's Table 4, without our gripper "
                      "and object, which is the like-for-like figure to set against 24.35 N·m."]
    lines += ["", "## Why the figures differ", "",
              "- **Different motions.** The paper's motions were taught by hand from wherever the arm was; ours start",
              "  at the home pose beside the armrest, approach along the tool axis, lift, and bring the object to the",
              "  user's hand (or set it down). Extents depend on where the objects stand: we placed the fixtures",
              "  (docs/SCENE.md) so that the paper's six ADLs are reachable from the default mount, not at the",
              "  paper's unknown positions; each task-part difference over 5 cm is explained above.",
              "- **Torque.** Our model carries a 0.82 kg two-finger gripper and the grasped object (bottle 0.5 kg,",
              "  cup 0.3 kg, the oven door's hinge resistance 1.5 kg, ...); the paper's Table 4 is the arm alone.",
              "  Gravity dominates (our speeds are capped near the user: 0.25 m/s within 0.3 m of the body, 0.15 m/s",
              "  near the head), so the peak is set by how far out the arm reaches with how much mass: the oven",
              "  door's handle, 0.6 m out with 1.5 kg, loads J2 most. The arm-alone column is the comparison with the paper's 24.35 N·m; J2",
              "  carries the largest load in both, well under its 50 N·m rating.",
              "- **Energy** (the paper's objective (d), `∫ Σ|τ_i q̇_i| dt`): the paper gives no numbers; ours are",
              "  mechanical work at the joints, not electrical energy, and grow with the slow near-user speeds",
              "  (holding the arm against gravity costs no mechanical work but every lift does).",
              "- **Verdicts.** The other five Table 1 ADLs are in `adl-motion demo` and `feasibility`: medicine and",
              "  jar-lid motions are planned with a `caveat` (kinematics only: the paper's reason, the two-finger",
              "  gripper, is outside a motion planner); the phone is planned in speaker mode (`variant`), since the",
              "  ear pose is inside the user's head margin; hold_heavy plans 2 kg and refuses 10 lb with the",
              "  gripper for `payload_limit` (and 2.9-4.18 kg for joint3's `torque_limit`); feeding presents the",
              "  bite: the spoon stops at a stand-off in front of the mouth (40 mm by default, docs/SAFETY.md) and",
              "  the user leans in, where the paper's arm was to bring the food to the mouth. door_open is the",
              "  paper's hinged door (the oven; the refrigerator as a variant); the drawer is `drawer_open`.",
              ""]
    Path(path).write_text("\n".join(lines))
