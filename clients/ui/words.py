"""Plain words for the people using the arm: reason codes, body names, outcomes.

The service's messages are written for engineers ("phone - head (-47 mm clearance)"); the page shows
these sentences instead, with the original message kept under "Details".
"""

from __future__ import annotations

import math
import re

_USER_PARTS = {
    "face": "your face", "head": "your head", "neck": "your neck", "torso": "your body", "chest": "your body",
    "upper_arm": "your upper arm", "forearm": "your forearm", "hand": "your hand", "thigh": "your lap",
    "shank": "your leg", "foot": "your foot",
}
_CHAIR_PARTS = {
    "chassis": "the wheelchair base", "drive_wheel": "a wheelchair wheel", "caster": "a wheelchair wheel",
    "seat": "the seat", "seat_frame": "the seat", "backrest": "the backrest", "headrest": "the headrest",
    "headrest_post": "the headrest", "armrest": "the armrest", "armrest_post": "the armrest",
    "joystick": "the joystick", "footplate": "the footplate", "legrest": "the leg rest",
    "mount": "the arm's mount", "mount_bracket": "the arm's mount", "floor": "the floor",
}


def thing(name: str) -> str:
    """A body name of the scene or the arm as a person would say it."""
    n = name.strip()
    if re.fullmatch(r"link\d|link_base|base|gripper|tool|flange|attached", n):
        return "the arm"
    side = ""
    m = re.fullmatch(r"(.+)_(left|right)", n)
    if m:
        n, side = m.group(1), m.group(2)
    if n in _USER_PARTS:
        s = _USER_PARTS[n]
        return f"your {side} {s[5:]}" if side else s
    if n in _CHAIR_PARTS:
        s = _CHAIR_PARTS[n]
        return f"the {side} {s[4:]}" if side and s.startswith("the ") else s
    words = n.replace("_on_", " on the ").replace("_", " ")
    return f"the {words}"


REASONS = {
    "unreachable": "The arm cannot reach that far from where it is mounted.",
    "joint_limits": "The arm's joints cannot turn far enough for this.",
    "no_path": "No safe way was found for the arm around you and the wheelchair.",
    "torque_limit": "This would overload the arm's motors: too heavy at that distance.",
    "payload_limit": "The object is too heavy for the arm to hold.",
    "start_in_collision": "The arm is too close to something to start safely. Move it back to rest first.",
    "orientation_constraint": "The arm cannot keep the object level along the way.",
    "cartesian_discontinuity": "The arm cannot follow the required straight movement smoothly.",
    "parameterization_failed": "No safe speed could be found for this movement.",
    "setpoint_generation_failed": "No smooth, safe movement could be made for this.",
    "zero_length_path": "The arm is already there.",
    "busy": "The planner is busy with other requests. Try again in a moment.",
    "timeout": "The arm service did not answer in time. Try again.",
    "service_unavailable": "The arm service is not answering.",
    "start_mismatch": "The arm has moved since this motion was planned. Plan it again.",
    "arm_absent": "The arm is not connected.",
    "arm_state_stale": "The arm is not reporting its position.",
    "arm_moving": "The arm is still moving. Wait until it stops.",
    "executing": "The arm is already doing something. Stop it or wait until it finishes.",
    "unknown_plan": "This motion plan expired. Plan it again.",
    "invalid_plan": "This motion plan failed the safety checks. Plan it again.",
    "unknown_adl": "This task is not known to the arm service.",
    "invalid_request": "The request was not understood by the arm service.",
    "internal_error": "Something went wrong inside the arm service.",
    "arm_fault": "The arm has a fault. A helper can clear it on this screen; then choose the task again.",
    "arm_not_in_fault": "The arm has no fault to clear.",
}


def reason_text(code: str, detail: dict | None = None) -> str:
    """One or two short sentences for an error or infeasibility reason, from its code and its
    structured facts (a collision's ``bodies``: the closest pair, as the planner names them)."""
    if code == "collision":
        bodies = (detail or {}).get("bodies")
        if isinstance(bodies, (list, tuple)) and len(bodies) == 2 and all(isinstance(b, str) for b in bodies):
            ta, tb = thing(bodies[0]), thing(bodies[1])
            if tb.startswith("the arm") and not ta.startswith("the arm"):
                ta, tb = tb, ta
            if ta == tb:
                return f"{ta[0].upper()}{ta[1:]} would hit itself."
            return f"{ta[0].upper()}{ta[1:]} would come too close to {tb}."
        return "The arm would come too close to you, the wheelchair or something nearby."
    if code in REASONS:
        return REASONS[code]
    return "This is not possible right now."


ABORT_REASONS = {
    "arm_heartbeat_lost": "The arm stopped reporting its position, so the motion was stopped.",
    "arm_fault": "The arm reported a fault, so the motion was stopped.",
    "arm_lost": "The arm disconnected, so the motion was stopped.",
    "internal_error": "Something went wrong in the arm service; the arm was stopped.",
}


def outcome_text(event: dict) -> tuple[str, str]:
    """(heading, sentence) for a terminal execution event."""
    kind = event.get("event")
    if kind == "done":
        return "Done", "The arm finished the task and is holding still."
    if kind == "stopped":
        why = str(event.get("reason") or "")
        if why.startswith("ui safety stop"):
            if "arm" in why:
                return "Stopped for safety", "The arm stopped reporting its position, so the motion was stopped."
            return "Stopped for safety", "This screen was closed or stopped responding, so the arm was stopped. It is holding still."
        return "Stopped", "The arm stopped and is holding still."
    if kind == "aborted":
        code = str(event.get("reason") or "")
        return "Stopped for safety", ABORT_REASONS.get(code, "The motion was stopped for safety. The arm is holding still.")
    return "Finished", "The motion has ended."


# Why the arm controller latched its fault (its state's ``fault.check``), in the user's words.
FAULT_CHECKS = {
    "jump": "The arm was sent a position too far from where it was, so it stopped itself.",
    "position_limit": "The arm was sent a position beyond one of its joints' limits, so it stopped itself.",
    "velocity_limit": "The arm was asked to turn a joint too fast, so it stopped itself.",
    "non_finite": "The arm was sent a command it could not read, so it stopped itself.",
}
FAULT_HOLD = "It is holding where it stands and will not move until its fault is cleared."


def fault_text(fault: dict) -> str:
    """An arm controller's latched fault (its state's ``fault``: ``code``, ``check``, ``joint``,
    ``mode_before``...) in plain words; a fault without facts (a controller that does not say) too."""
    check = fault.get("check")
    if check == "jump" and fault.get("mode_before") in ("stopping", "idle"):
        # the watchdog's case: the commands paused, the arm stopped, the commands resumed where they were
        text = "The commands to the arm paused, so it stopped itself; the next command was too far from where it stood."
    else:
        text = FAULT_CHECKS.get(check, "The arm reported a fault and stopped itself.")
    return f"{text} {FAULT_HOLD}"


def step_text(label: str) -> str:
    """A segment label of the plan ("approach bottle_on_floor") in plain words."""
    s = label.replace("_on_", " on the ").replace("_", " ").replace("the user's", "your").strip()
    s = re.sub(r"^bring to ", "bring it to ", s)
    s = re.sub(r"\b(above|approach|lift|with|to) (?!the |your |a )([a-z])", r"\1 the \2", s)
    return s[:1].upper() + s[1:]


# What the arm will do, in the user's words; the seed paper's Table 1 title is the secondary line.
PLAIN_TITLES = {
    "ground_pick": "Pick up the bottle from the floor",
    "table_pick": "Move the cup on the table",
    "shelf_pick": "Fetch the item from the upper shelf",
    "hold_medicine": "Bring me the pill bottle",
    "pen_draw": "Draw on the board with the pen",
    "door_open": "Open and close the oven door",
    "feed": "Bring a spoonful from the plate to my mouth",
    "closet_hanger": "Take the hanger out of the closet",
    "phone_ear": "Hold the phone for me",
    "hold_heavy": "Bring me the heavy block",
    "jar_lid": "Open the jar",
}


# How an ADL was planned (the plan's "variant"), in the user's words.
VARIANT_TEXT = {
    "speaker": "The phone is held in front of your face, on speaker (your ear is too close to keep it safe).",
    "ear": "The phone is held at your ear.",
    "oven": "The arm holds the oven door's handle, lets the door down and closes it again.",
    "fridge": "The arm holds the refrigerator door's handle, swings it open and closes it again.",
    "presentation": "The spoon stops a few centimetres in front of your mouth and waits: lean in to take the bite.",
}


def plan_note(summary: dict) -> str:
    """What the user should know about a plan beside its duration: the way it is done, and what
    it leaves out (the plan's ``variant`` and ``caveat``); "" if nothing."""
    parts = []
    if summary.get("variant") in VARIANT_TEXT:
        parts.append(VARIANT_TEXT[summary["variant"]])
    if summary.get("caveat"):
        left_out = summary["caveat"].split("; ", 1)[-1]
        parts.append(f"Only the arm's movement is planned: {left_out}.")
    return " ".join(parts)


def plain_title(adl_id: str, paper_title: str) -> str:
    return PLAIN_TITLES.get(adl_id, paper_title)


def clearance_lines(user_cm: float | None, any_cm: float | None) -> list[str]:
    """The clearance to the person and to everything else, as two separate sentences."""
    out = []
    if user_cm is not None:
        out.append(f"Closest the arm comes to you: {user_cm:.0f} cm." if user_cm >= 1 else
                   f"Closest the arm comes to you: {user_cm * 10:.0f} mm.")
    if any_cm is not None:
        near = f"{any_cm:.0f} cm" if any_cm >= 1 else f"{any_cm * 10:.0f} mm"
        out.append(f"Closest to the wheelchair and everything else around: at least {near}.")
    return out


def _fact_value(key: str, v) -> str:
    if isinstance(v, bool) or v is None:
        return {True: "yes", False: "no", None: "-"}[v]
    if isinstance(v, (list, tuple)):
        return ", ".join(_fact_value(key, x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_fact_value(k, x)}" for k, x in v.items())
    if isinstance(v, float):
        if key.endswith("_rad_s"):
            return f"{math.degrees(v):.1f}°/s"
        if key.endswith("_m"):
            return f"{v * 1000:.0f} mm"
        if key.endswith("_rad"):
            return f"{math.degrees(v):.1f}°"
        for suffix, unit in (("_kg", "kg"), ("_nm", "N·m"), ("_s", "s"), ("_mps", "m/s")):
            if key.endswith(suffix):
                return f"{v:.3g} {unit}"
        return f"{v:.3g}"
    return str(v)


def detail_rows(code: str, detail: dict | None) -> list[list[str]]:
    """The caregiver's detail of a refusal as a small table: the reason code, then the error's
    structured facts with units (lengths in mm, angles in degrees)."""
    rows = [["reason", code]]
    for k, v in (detail or {}).items():
        if k in ("fix",):
            continue
        name = re.sub(r"_(rad_s|m|rad|kg|nm|s|mps)$", "", k).replace("_", " ")
        rows.append([name, _fact_value(k, v)])
    return rows[:10]
