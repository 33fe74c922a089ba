"""Mounting design exploration: sweep the xArm6 base position on the wheelchair, judge the Table 1
ADLs from each (planner/feasibility/, mount variants), measure the door-passage width of each in
its narrowest collision-free stow pose (reports/workspace.py), rank, and draw the result.

A mount is the xArm base position in the wheelchair frame (rpy 0); the wheelchair's mount column
moves with it (the scene variant sets ``wheelchair.mount_base_position``). Ranking: most ADLs
feasible first, then the narrowest stow width.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from core.errors import AdlMotionError, InvalidInput
from planner.adl_catalog import ADL_CATALOG
from planner.api import Planner
from planner.feasibility import run_feasibility, variant_scene_file

from .workspace import DOOR_CLEAR_M, _Status, stow_search


@dataclass(frozen=True)
class MountOptions:
    xs: tuple[float, ...] = (0.05, 0.18, 0.30)
    ys: tuple[float, ...] = (-0.37, -0.41, -0.45)
    zs: tuple[float, ...] = (0.50, 0.60, 0.70)
    mode: str = "plan"
    seed: int = 1
    adls: tuple[str, ...] | None = None
    stow_samples: int = 4000
    door_clear_m: float = DOOR_CLEAR_M


def mount_id(p) -> str:
    return "x{:+.2f}y{:+.2f}z{:.2f}".format(*p)


def mount_sweep(out_dir, opts: MountOptions | None = None, workers: int = 1, progress: bool = False,
                journal: str | None = None) -> dict:
    opts = opts or MountOptions()
    adls = list(opts.adls) if opts.adls else list(ADL_CATALOG)
    for a in adls:
        if a not in ADL_CATALOG:
            raise InvalidInput(f"unknown ADL {a!r}; choose from {list(ADL_CATALOG)}", code="unknown_adl", field="adls")
    positions = [tuple(float(v) for v in p) for p in itertools.product(opts.xs, opts.ys, opts.zs)]
    if not positions:
        raise InvalidInput("no mount positions to sweep; give --x, --y and --z values", field="x")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    mounts, invalid = {}, []
    planner = Planner()
    for p in positions:
        m = {"id": mount_id(p), "position": list(p), "rpy": [0.0, 0.0, 0.0]}
        try:  # a mount where the arm's own base would sit in the chair is refused by the scene loader
            planner.pipeline(variant_scene_file("default", None, m))
        except AdlMotionError as e:
            invalid.append({**m, "error": e.to_dict()["error"]})
            continue
        mounts[m["id"]] = m
    if not mounts:
        raise InvalidInput("every mount position is invalid: " + "; ".join(f"{m['id']}: {m['error']['message']}" for m in invalid),
                           code="invalid_mount", field="mount")
    doc = {"name": "mounts", "seed": opts.seed, "mode": opts.mode, "mounts": mounts,
           "sweep": {"mount": list(mounts)}, "goals": [{"id": a, "adl": a} for a in adls]}
    feas = run_feasibility(doc, workers=workers, journal=journal, progress=progress)
    by_mount: dict[str, dict] = {m: {} for m in mounts}
    for r in feas["results"]:
        by_mount[r["mount"]][r["adl"]] = r
    rows = []
    status = _Status(progress, "mounts")
    for k, (mid, m) in enumerate(mounts.items()):
        status.update(f"stow-pose search, mount {k + 1}/{len(mounts)} ({mid})")
        scene_file = variant_scene_file("default", None, m)
        checker = planner.pipeline(scene_file).checker
        stow = stow_search(planner, checker, opts.stow_samples, opts.seed, rounds=60)
        res = by_mount[mid]
        feasible = [a for a in adls if res[a]["feasible"]]
        width = stow.get("total_width_m") if stow.get("ok") else None
        rows.append({"id": mid, "position": m["position"], "n_adls": len(adls), "n_feasible": len(feasible), "feasible": feasible,
                     "reasons": {a: res[a]["reason"] for a in adls},
                     "details": {a: res[a]["detail"] for a in adls if not res[a]["feasible"]},
                     "stow_width_m": width, "stow_q": stow.get("q"),
                     "door_margin_m": round(opts.door_clear_m - width, 4) if width is not None else None,
                     "fits_door": bool(width is not None and width <= opts.door_clear_m)})
    status.close()
    rows.sort(key=lambda r: (-r["n_feasible"], r["stow_width_m"] if r["stow_width_m"] is not None else 9.0, r["id"]))
    fig = out / "mounts.png"
    _figure(fig, rows, adls, opts)
    result = {"ok": True, "mode": opts.mode, "adls": adls, "mounts": rows, "best": rows[0], "figure": str(fig), "invalid_mounts": invalid,
              "door_clear_m": opts.door_clear_m, "options": asdict(opts), "elapsed_s": round(time.perf_counter() - t0, 2),
              "feasibility_summary": feas["summary"]}
    (out / "mounts.json").write_text(json.dumps(result, indent=1, allow_nan=False))
    result["json"] = str(out / "mounts.json")
    return result


def _figure(path, rows, adls, opts) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    M = np.array([[1 if a in r["feasible"] else 0 for a in adls] for r in rows])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(14, 0.6 * len(rows) + 3), gridspec_kw={"width_ratios": [3, 1]}, sharey=True)
    ax.imshow(M, cmap=ListedColormap(["#f4c7c3", "#b7e1cd"]), vmin=0, vmax=1, aspect="auto")
    for i, r in enumerate(rows):
        for j, a in enumerate(adls):
            # the whole reason code, a word per line, so that it fits its cell
            ax.text(j, i, "ok" if M[i, j] else r["reasons"][a].replace("_", "\n"), ha="center", va="center",
                    fontsize=8, linespacing=0.9)
    ax.set_xticks(range(len(adls)), adls, rotation=45, ha="right", fontsize=8)
    ax.set_yticks(range(len(rows)), [", ".join(f"{v * 1000:.0f}" for v in r["position"]) + f" mm  ({r['n_feasible']}/{r['n_adls']})"
                                     for r in rows], fontsize=8)
    ax.set_ylabel("mount x, y, z (wheelchair frame)  (ADLs feasible)", fontsize=8)
    ax.set_title(f"Table 1 ADLs feasible per mount ({opts.mode} mode), best first")
    w = [r["stow_width_m"] * 1000 if r["stow_width_m"] is not None else np.nan for r in rows]
    ax2.barh(range(len(rows)), w, color=["#2c7fb8" if r["fits_door"] else "#d95f02" for r in rows])
    ax2.axvline(opts.door_clear_m * 1000, color="k", linestyle="--", label=f"door {opts.door_clear_m * 1000:.0f} mm")
    ax2.set_xlabel("width in the narrowest stow pose [mm]")
    lo = np.nanmin(w) if np.isfinite(w).any() else 600
    ax2.set_xlim(min(lo, opts.door_clear_m * 1000) - 80, max(np.nanmax(w) if np.isfinite(w).any() else 900, opts.door_clear_m * 1000) + 40)
    ax2.legend(fontsize=8, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


__all__ = ["MountOptions", "mount_sweep", "mount_id"]
