"""The arm's collision envelope (arm.yaml): capsules per link, in each link's MDH frame."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml

ARM_FILE = Path(__file__).with_name("arm.yaml")
LINK_ORDER = ("link_base", "link1", "link2", "link3", "link4", "link5", "link6", "gripper")


@dataclass(frozen=True)
class ArmCapsule:
    link: str  # body name used by the checker and the URDF
    parent: str  # the kinematic frame it rides on: link_base, link1..link6
    radius: float
    a: tuple[float, float, float]
    b: tuple[float, float, float]


@lru_cache(maxsize=None)
def load_arm_shapes(path: str | None = None) -> tuple[ArmCapsule, ...]:
    doc = yaml.safe_load(Path(path or ARM_FILE).read_text())
    out = []
    for name, spec in doc["links"].items():
        parent, shapes = (spec["parent"], spec["shapes"]) if isinstance(spec, dict) else (name, spec)
        for s in shapes:
            out.append(ArmCapsule(name, parent, float(s["radius"]), tuple(map(float, s["a"])), tuple(map(float, s["b"]))))
    return tuple(out)


@lru_cache(maxsize=None)
def load_arm_acm(path: str | None = None) -> tuple[tuple[str, str], ...]:
    """Allowed pairs of arm.yaml (arm links, 'attached', and the wheelchair's 'mount')."""
    doc = yaml.safe_load(Path(path or ARM_FILE).read_text())
    out = []
    for i, pair in enumerate(doc.get("allowed_collisions") or []):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(n, str) for n in pair)):
            raise ValueError(f"{path or ARM_FILE}: allowed_collisions[{i}]: expected [body_a, body_b], got {pair!r}")
        out.append((pair[0], pair[1]))
    return tuple(out)
