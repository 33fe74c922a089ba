"""Workspace report (reports/workspace.py): figures produced and non-empty, extents.json consistent,
the stow search's pose is collision-free and no wider than HOME; mount sweep (reports/mounts.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.arm import HOME
from planner.api import Planner
from reports.workspace import WorkspaceOptions, arm_extent_w, chair_extent_w, stow_search, workspace_report


@pytest.fixture(scope="module")
def planner():
    return Planner()


@pytest.fixture(scope="module")
def report(tmp_path_factory, planner):
    out = tmp_path_factory.mktemp("ws")
    opts = WorkspaceOptions(samples=1500, voxel_m=0.25, orientations=4, stow_samples=1500, adls=("hold_medicine", "door_open"))
    return out, workspace_report(out, opts, planner=planner)


def _png_ok(path):
    import matplotlib.image as mpimg

    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    img = mpimg.imread(path)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert float(np.std(img[..., :3])) > 0.01  # not a blank canvas


def test_figures_produced_and_non_empty(report):
    out, doc = report
    names = {p.split("/")[-1] for p in doc["figures"]}
    assert {"workspace_reachable.png", "workspace_dexterity.png", "workspace_adl_paths.png", "workspace_adl_views.png",
            "workspace_extents.png", "workspace_torques.png", "workspace_energy.png", "workspace_door.png"} <= names
    for p in doc["figures"]:
        _png_ok(p)
    html = (out / "report.html").read_text()
    assert all(n in html for n in names) and "Door passage" in html


def test_extents_json(report, planner):
    out, doc = report
    e = json.loads((out / "extents.json").read_text())
    assert e["frame"] == "wheelchair"
    by = {a["id"]: a for a in e["adls"]}
    assert set(by) == {"hold_medicine", "door_open"}
    for a in e["adls"]:
        if a["feasible"]:
            assert len(a["extent_cm"]) == 3 and all(v >= 0 for v in a["extent_cm"])
            assert all(hi >= lo for lo, hi in zip(a["min_w"], a["max_w"]))
            assert len(a["peak_torque_nm"]) == 6 and a["energy_j"] > 0
        else:
            assert a["reason"] != "ok" and a["detail"]
    if by["door_open"]["feasible"]:
        assert by["door_open"]["paper_reach_cm"] == [45.75, 36.39, 87.63]
        assert len(by["door_open"]["extent_minus_paper_cm"]) == 3
    r = e["reachability"]
    assert 0 < r["n_reachable"] <= r["n_tested"] <= r["n_voxels"] and 0 < r["mean_dexterity_reachable"] <= 1
    d = e["door"]
    assert d["door_clear_m"] == pytest.approx(0.813)
    assert d["total_width_m"] >= d["wheelchair_width_m"] > 0.5
    assert d["fits"] == (d["total_width_m"] <= 0.813)
    assert d["margin_m"] == pytest.approx(0.813 - d["total_width_m"], abs=1e-4)
    assert d["total_width_m"] <= d["home_width_m"] + 1e-9


def test_stow_pose_is_collision_free_and_narrowest(planner):
    checker = planner.pipeline().checker
    s = stow_search(planner, checker, 800, seed=2, rounds=20)
    q = np.array(s["q"])
    assert not checker.check(q).collision
    assert planner.robot.limits.position_violations(q) == []
    lo, hi = arm_extent_w(planner.kin, checker.scene, q[None])
    chair = chair_extent_w(checker.scene)
    width = max(hi[0, 1], chair[1, 1]) - min(lo[0, 1], chair[1, 0])
    assert width == pytest.approx(s["total_width_m"], abs=1e-4)
    assert s["total_width_m"] <= s["home_width_m"] + 1e-9


def test_arm_extent_grows_when_the_arm_reaches_out(planner):
    scene = planner.pipeline().checker.scene
    out = np.array([-np.pi / 2, 1.0, -2.0, 0, 0, 0])  # stretched to the right
    lo, hi = arm_extent_w(planner.kin, scene, np.array([HOME, out]))
    assert lo[1, 1] < lo[0, 1] - 0.3


def test_mount_sweep(tmp_path):
    from reports.mounts import MountOptions, mount_sweep

    opts = MountOptions(xs=(0.10, 0.18), ys=(-0.41,), zs=(0.60,), mode="reach", adls=("table_pick", "feed", "pen_draw"), stow_samples=400)
    doc = mount_sweep(tmp_path, opts)
    assert len(doc["mounts"]) == 2
    keys = [(-m["n_feasible"], m["stow_width_m"]) for m in doc["mounts"]]
    assert keys == sorted(keys)
    assert doc["best"] == doc["mounts"][0]
    for m in doc["mounts"]:
        assert m["n_adls"] == 3 and set(m["reasons"]) == {"table_pick", "feed", "pen_draw"}
        assert m["n_feasible"] == sum(r == "ok" for r in m["reasons"].values())
    _png_ok(doc["figure"])
    assert json.loads((tmp_path / "mounts.json").read_text())["best"]["id"] == doc["best"]["id"]
