"""Parametric bodies: the wheelchair (bodies/wheelchair.yaml) and the seated user (bodies/anthropometry.yaml).

Both are built in the ``wheelchair`` frame. The user sits against the backrest on the seat with
thighs level, forearms on the armrests and feet on the footplate; every coordinate below follows
from the parameters, so a size change moves every body consistently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from core.poses import Pose

from .spec import BodySpec, Where, as_where, box, capsule_between, cylinder_between, rotation_z_to, sphere

HERE = Path(__file__).parent
WHEELCHAIR_FILE = HERE / "bodies" / "wheelchair.yaml"
ANTHRO_FILE = HERE / "bodies" / "anthropometry.yaml"

_WC_REQUIRED_NUM = (
    "overall_width", "seat_height", "seat_width", "seat_depth", "seat_thickness", "seat_front_x",
    "backrest_height", "backrest_thickness", "headrest_width", "headrest_height", "headrest_thickness", "headrest_gap",
    "armrest_height", "armrest_length", "armrest_width", "armrest_thickness", "armrest_front_x",
    "chassis_length", "chassis_width", "chassis_rear_x", "chassis_bottom", "chassis_top",
    "drive_wheel_radius", "drive_wheel_width", "caster_radius", "caster_width", "caster_front_x", "caster_rear_x",
    "caster_track", "footplate_length", "footplate_width", "footplate_thickness", "footplate_front_x", "legrest_width",
    "joystick_x",
)
_ANTHRO_KEYS = (
    "stature", "acromialheight", "sittingheight", "eyeheightsitting", "biacromialbreadth", "chestbreadth", "chestdepth",
    "hipbreadthsitting", "buttockkneelength", "buttockpopliteallength", "poplitealheight", "shoulderelbowlength",
    "radialestylionlength", "elbowrestheight", "thighclearance", "handlength", "handbreadth", "headlength",
    "headbreadth", "tragiontopofhead", "neckcircumference", "calfcircumference", "footlength", "footbreadthhorizontal",
)


@lru_cache(maxsize=None)
def _yaml(path: str) -> dict:
    return yaml.safe_load(Path(path).read_text())


def wheelchair_params(overrides: dict | None = None, source: "str | Where" = str(WHEELCHAIR_FILE)) -> dict:
    """Defaults from wheelchair.yaml with a scene's overrides applied; validated."""
    where = as_where(source)
    p = dict(_yaml(str(WHEELCHAIR_FILE)))
    p["margins"] = dict(p["margins"])
    if not isinstance(overrides or {}, dict):
        raise where.err(("wheelchair",), "expected a mapping", "give wheelchair parameters as key: value pairs")
    for k, v in (overrides or {}).items():
        if k not in p:
            raise where.unknown_key(("wheelchair",), k, f"use only the wheelchair parameters {sorted(p)}")
        if k == "margins":
            if not isinstance(v, dict) or set(v) - set(p["margins"]):
                raise where.err(("wheelchair", "margins"), "not a mapping of known margins",
                                f"give a mapping with keys {sorted(p['margins'])} (m)")
            p["margins"].update(v)
        else:
            p[k] = v
    for k in _WC_REQUIRED_NUM:
        v = p[k]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise where.err(("wheelchair", k), "must be a finite number", "give metres")
        if not k.endswith("_x") and v <= 0:
            raise where.err(("wheelchair", k), "must be positive", "give a positive length in metres")
    if p["footplate_top"] != "auto" and not (isinstance(p["footplate_top"], (int, float)) and p["footplate_top"] > 0):
        raise where.err(("wheelchair", "footplate_top"), "neither 'auto' nor a positive height", "give 'auto' or a height in metres")
    for k in ("joystick_side", "mount_side"):
        if p[k] not in ("left", "right"):
            raise where.err(("wheelchair", k), "side must be 'left' or 'right'", "write left or right")
    return p


def anthropometry(size: str, source: "str | Where" = str(ANTHRO_FILE)) -> tuple[str, dict, dict]:
    """(canonical size name, dimensions, region margins) for a body size such as p50."""
    doc = _yaml(str(ANTHRO_FILE))
    name = doc["aliases"].get(size, size) if isinstance(size, str) else None
    if name not in doc["sizes"]:
        raise as_where(source).err(("user", "size"), "an unknown body size",
                                   f"use one of {sorted(doc['sizes']) + sorted(doc['aliases'])}")
    dims = doc["sizes"][name]
    missing = [k for k in _ANTHRO_KEYS if k not in dims]
    if missing:
        raise Where(str(ANTHRO_FILE)).err(("sizes", name, missing[0]), "missing dimension", "add it (metres)")
    return name, dict(dims), dict(doc["margins"])


@dataclass(frozen=True)
class SeatGeometry:
    """Where the user sits: derived from the wheelchair parameters, shared by both builders."""

    seat_top: float
    seat_rear_x: float  # front face of the backrest = the user's buttocks
    armrest_top: float
    armrest_y: float  # |y| of the armrest centre line


def seat_geometry(p: dict) -> SeatGeometry:
    return SeatGeometry(
        seat_top=p["seat_height"],
        seat_rear_x=p["seat_front_x"] - p["seat_depth"],
        armrest_top=p["seat_height"] + p["armrest_height"],
        armrest_y=p["seat_width"] / 2 + p["armrest_width"] / 2,
    )


def footplate_top(p: dict, dims: dict | None) -> float:
    if p["footplate_top"] != "auto":
        return float(p["footplate_top"])
    if dims is None:
        return 0.07
    # fitted: thighs level on the cushion; never below the chassis' ground clearance
    return max(0.03, p["seat_height"] - dims["poplitealheight"])


def build_wheelchair(p: dict, dims: dict | None) -> tuple[tuple[BodySpec, ...], Pose]:
    """Wheelchair bodies and the default mount (wheelchair -> base)."""
    g = seat_geometry(p)
    m = p["margins"]
    mw = m["wheelchair"]
    W = "wheelchair"
    out: list[BodySpec] = []
    zc = (p["chassis_bottom"] + p["chassis_top"]) / 2
    out.append(box("chassis", (p["chassis_length"], p["chassis_width"], p["chassis_top"] - p["chassis_bottom"]),
                   (p["chassis_rear_x"] + p["chassis_length"] / 2, 0.0, zc), mw, W))
    wy = p["overall_width"] / 2 - p["drive_wheel_width"] / 2
    for side, s in (("left", 1), ("right", -1)):
        r = p["drive_wheel_radius"]
        out.append(cylinder_between(f"drive_wheel_{side}", (0.0, s * (wy - p["drive_wheel_width"] / 2), r),
                                    (0.0, s * (wy + p["drive_wheel_width"] / 2), r), r, mw, W))
        for end, x in (("front", p["caster_front_x"]), ("rear", p["caster_rear_x"])):
            rc, cy = p["caster_radius"], p["caster_track"] / 2
            out.append(cylinder_between(f"caster_{end}_{side}", (x, s * (cy - p["caster_width"] / 2), rc),
                                        (x, s * (cy + p["caster_width"] / 2), rc), rc, mw, W))
    st = p["seat_thickness"]
    out.append(box("seat", (p["seat_depth"], p["seat_width"], st),
                   (g.seat_rear_x + p["seat_depth"] / 2, 0.0, g.seat_top - st / 2), mw, W))
    # seat post: the seat frame down to the chassis
    post_h = g.seat_top - st - p["chassis_top"]
    if post_h > 0:
        out.append(box("seat_frame", (p["seat_depth"] * 0.8, p["seat_width"] * 0.8, post_h),
                       (g.seat_rear_x + p["seat_depth"] / 2, 0.0, p["chassis_top"] + post_h / 2), mw, W))
    bt = p["backrest_thickness"]
    out.append(box("backrest", (bt, p["seat_width"], p["backrest_height"]),
                   (g.seat_rear_x - bt / 2, 0.0, g.seat_top + p["backrest_height"] / 2), mw, W))
    # headrest: behind the user's head (head height from the anthropometry, else a 50th-percentile guess)
    sit_h = dims["sittingheight"] if dims else 0.91
    head_len = dims["headlength"] if dims else 0.20
    head_cx = g.seat_rear_x + (dims["chestdepth"] if dims else 0.25) / 2 + 0.02
    hz = g.seat_top + sit_h - 0.12
    ht = p["headrest_thickness"]
    hx = head_cx - head_len / 2 - p["headrest_gap"] - ht / 2
    out.append(box("headrest", (ht, p["headrest_width"], p["headrest_height"]), (hx, 0.0, hz), mw, W))
    if hz - p["headrest_height"] / 2 > g.seat_top + p["backrest_height"]:
        top = g.seat_top + p["backrest_height"]
        bottom = hz - p["headrest_height"] / 2
        out.append(box("headrest_post", (0.03, 0.03, bottom - top), (g.seat_rear_x - bt / 2, 0.0, (top + bottom) / 2), mw, W))
    at = p["armrest_thickness"]
    ax0 = p["armrest_front_x"] - p["armrest_length"]
    for side, s in (("left", 1), ("right", -1)):
        out.append(box(f"armrest_{side}", (p["armrest_length"], p["armrest_width"], at),
                       (ax0 + p["armrest_length"] / 2, s * g.armrest_y, g.armrest_top - at / 2), mw, W))
        # armrest post down to the seat frame
        post = g.armrest_top - at - (g.seat_top - st)
        out.append(box(f"armrest_post_{side}", (0.04, 0.03, post),
                       (ax0 + 0.06, s * g.armrest_y, g.seat_top - st + post / 2), mw, W))
    js = p["joystick_size"]
    jside = 1 if p["joystick_side"] == "left" else -1
    jy = jside * (g.armrest_y + p["armrest_width"] / 2 - js[1] / 2)
    out.append(box("joystick", tuple(js), (p["joystick_x"], jy, g.armrest_top + js[2] / 2), m["joystick"], W))
    fz = footplate_top(p, dims)
    ft = p["footplate_thickness"]
    fx = p["footplate_front_x"] - p["footplate_length"] / 2
    out.append(box("footplate", (p["footplate_length"], p["footplate_width"], ft), (fx, 0.0, fz - ft / 2), mw, W))
    # central legrest: from under the seat front down to the footplate
    lx0, lz0 = p["seat_front_x"] - 0.05, g.seat_top - st
    lx1, lz1 = fx - p["footplate_length"] / 2 + 0.02, fz - ft / 2
    out.append(capsule_between("legrest", (lx0, 0.0, lz0), (lx1, 0.0, lz1), p["legrest_width"] / 2, mw, W))
    # the arm's mount: a column from the chassis side up to just below the xArm base
    bx, by, bz = (float(v) for v in p["mount_base_position"])
    if p["mount_side"] == "left":
        by = -by
    cs = p["mount_column_size"]
    col_bottom = p["chassis_bottom"] + 0.05
    out.append(box("mount", (cs[0], cs[1], bz - col_bottom), (bx, by, (bz + col_bottom) / 2), m["mount"], W))
    # the bracket from the chassis' side to the column (at chassis height)
    y_in = math.copysign(p["chassis_width"] / 2, by)
    out.append(box("mount_bracket", (cs[0], abs(by - y_in), 0.06), (bx, (by + y_in) / 2, col_bottom + 0.03), m["mount"], W))
    mount = Pose.from_dict({"position": [bx, by, bz], "rpy": [float(v) for v in p["mount_base_rpy"]]})
    return tuple(out), mount


def build_user(p: dict, dims: dict, margins: dict) -> tuple[tuple[BodySpec, ...], dict[str, tuple[float, float, float]]]:
    """The seated user (capsules, spheres, boxes) and named landmarks (mouth, ears, ...)."""
    g = seat_geometry(p)
    d = dims
    U = "user"
    out: list[BodySpec] = []
    zs, xr = g.seat_top, g.seat_rear_x
    # Torso: a box from the cushion to the shoulders. Seated shoulder height is derived as
    # sitting height - (stature - acromial height): ANSUR II has no seated acromion height.
    z_sh = zs + d["sittingheight"] - (d["stature"] - d["acromialheight"])
    cd = d["chestdepth"]
    out.append(box("torso", (cd, d["chestbreadth"], z_sh - zs - 0.02), (xr + cd / 2, 0.0, zs + (z_sh - zs - 0.02) / 2),
                   margins["chest"], U, "chest"))
    # Head: a capsule (vertex to chin) with a face sphere at the front.
    head_h = 1.75 * d["tragiontopofhead"]  # vertex to menton, from the tragion-to-vertex height
    rh = d["headlength"] / 2
    hx = xr + cd / 2 + 0.02
    z_top = zs + d["sittingheight"]
    hc = z_top - head_h / 2
    seg = max(head_h - 2 * rh, 0.0)
    out.append(capsule_between("head", (hx, 0.0, hc - seg / 2), (hx, 0.0, hc + seg / 2), rh, margins["head"], U, "head"))
    z_eye = zs + d["eyeheightsitting"]
    z_mouth = z_eye - 0.075
    out.append(sphere("face", (hx + rh - 0.05, 0.0, z_mouth + 0.02), 0.06, margins["face"], U, "face"))
    r_neck = d["neckcircumference"] / (2 * math.pi)
    chin = hc - head_h / 2
    out.append(capsule_between("neck", (hx - 0.02, 0.0, z_sh - 0.05), (hx - 0.01, 0.0, chin + 0.03), r_neck, margins["neck"], U, "neck"))
    # Arms: upper arm from the shoulder down to the elbow resting on the armrest, forearm and hand forward.
    r_ua, r_fa, r_hand = 0.045, 0.035, d["handbreadth"] * 0.35
    z_el = g.armrest_top + r_fa
    for side, s in (("left", 1), ("right", -1)):
        ys = s * d["biacromialbreadth"] / 2
        S = np.array([xr + cd / 2, ys, z_sh - r_ua])
        ye = s * min(abs(ys) + 0.03, g.armrest_y)
        drop = S[2] - z_el
        # joint-centre length: acromion-radiale minus the shoulder cap and the elbow's own radius
        l_ua = d["shoulderelbowlength"] - r_ua - 0.02
        fwd = math.sqrt(max(l_ua ** 2 - drop ** 2 - (ye - ys) ** 2, 0.0))
        E = np.array([S[0] + fwd, ye, z_el])
        Wr = E + np.array([d["radialestylionlength"], 0.0, 0.0])
        H = Wr + np.array([d["handlength"] - 2 * r_hand, 0.0, 0.0])
        out.append(capsule_between(f"upper_arm_{side}", S, E, r_ua, margins["arms"], U, "arms"))
        out.append(capsule_between(f"forearm_{side}", E, Wr, r_fa, margins["arms"], U, "arms"))
        out.append(capsule_between(f"hand_{side}", Wr + np.array([r_hand, 0, 0]), H, r_hand, margins["hands"], U, "hands"))
    # Legs: thighs level on the cushion, shanks down to the footplate, feet on it.
    rt = d["thighclearance"] / 2
    fz = footplate_top(p, dims)
    r_sh = d["calfcircumference"] / (2 * math.pi)
    for side, s in (("left", 1), ("right", -1)):
        y = s * d["hipbreadthsitting"] / 4
        hip = np.array([xr + rt, y, zs + rt])
        knee = np.array([xr + d["buttockkneelength"] - rt, y, zs + rt])
        ankle = np.array([knee[0] + 0.04, y, fz + 0.07])
        out.append(capsule_between(f"thigh_{side}", hip, knee, rt, margins["lap"], U, "lap"))
        out.append(capsule_between(f"shank_{side}", knee, ankle, r_sh, margins["legs"], U, "legs"))
        fl = d["footlength"]
        out.append(box(f"foot_{side}", (fl, d["footbreadthhorizontal"], 0.08), (ankle[0] - 0.05 + fl / 2, y, fz + 0.04),
                       margins["feet"], U, "feet"))
    landmarks = {
        "mouth": (hx + rh + 0.01, 0.0, z_mouth),
        "ear_right": (hx, -d["headbreadth"] / 2, z_eye - 0.02),
        "ear_left": (hx, d["headbreadth"] / 2, z_eye - 0.02),
        "eyes": (hx + rh - 0.02, 0.0, z_eye),
        "head_top": (hx, 0.0, z_top),
        "lap": (xr + d["buttockkneelength"] * 0.6, 0.0, zs + 2 * rt),
    }
    return tuple(out), landmarks


def transform_body(b: BodySpec, T: np.ndarray) -> BodySpec:
    """The same body with its pose pre-multiplied by T (frame change)."""
    from dataclasses import replace

    return replace(b, pose=Pose.from_matrix(T @ b.matrix()))


__all__ = ["build_wheelchair", "build_user", "wheelchair_params", "anthropometry", "rotation_z_to", "transform_body"]
