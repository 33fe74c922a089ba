"""CLI: check, export-scene, scene (picture), and their structured errors."""

from __future__ import annotations

import json

import pytest

from clients.cli import main


def _run(capsys, *argv):
    code = main([*argv, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1])


def test_check_reply_follows_design(capsys):
    code, doc = _run(capsys, "check", "--joints", "0", "-0.5", "-1.0", "0", "1.5", "0")
    assert code == 0 and doc["ok"] is True
    assert set(doc) >= {"collision", "min_clearance_m", "closest"} and len(doc["closest"]) == 2
    code, doc = _run(capsys, "check", "--joints", "0", "0", "11", "0", "0", "0", "--deg", "--scene", "table")
    assert doc["collision"] is True and doc["min_clearance_m"] < 0


def test_export_scene_then_check_with_the_file(tmp_path, capsys):
    out = tmp_path / "w.json"
    code, doc = _run(capsys, "export-scene", "--scene", "shelf", "--frame", "wheelchair", "--out", str(out))
    assert code == 0 and doc["bodies"] > 30
    exported = json.loads(out.read_text())
    assert exported["frame"] == "wheelchair" and {"name", "shape", "size", "pose", "margin_m"} <= set(exported["bodies"][0])
    a = _run(capsys, "check", "--joints", "0.3", "-0.4", "-1.2", "0", "1.2", "0", "--scene", "shelf")[1]
    b = _run(capsys, "check", "--joints", "0.3", "-0.4", "-1.2", "0", "1.2", "0", "--scene", str(out))[1]
    assert a["collision"] == b["collision"] and a["min_clearance_m"] == pytest.approx(b["min_clearance_m"], abs=1e-9)


def test_scene_picture(tmp_path, capsys):
    png = tmp_path / "s.png"
    code, doc = _run(capsys, "scene", "--out", str(png), "--scene", "kitchen", "--joints", "0", "-0.5", "-1.0", "0", "1.5", "0")
    assert code == 0 and png.read_bytes()[:4] == b"\x89PNG" and doc["collision"] is False


@pytest.mark.parametrize("argv,code_name", [
    (["check", "--joints", "0", "0", "0"], "invalid_arguments"),
    (["check", "--joints", "0", "0", "0", "0", "0", "0", "--scene", "mars"], "unknown_scene"),
    (["check", "--joints", "0", "9", "0", "0", "0", "0"], "joint_limits"),
    (["export-scene", "--frame", "tool"], "invalid_arguments"),
    (["scene", "--out", "x.jpg"], "invalid_input"),
    (["check", "--joints", "0", "0", "0", "0", "0", "0", "--attached", "anvil"], "invalid_input"),
])
def test_cli_errors_are_structured(capsys, argv, code_name):
    code, doc = _run(capsys, *argv)
    assert code == 2 and doc["ok"] is False and doc["error"]["code"] == code_name and doc["error"]["message"]


def test_bad_scene_file_names_file_and_field(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: default\nbodies:\n  - {name: x, shape: cone, size: [1], pose: {position: [1, 0, 0], rpy: [0, 0, 0]}}\n")
    code, doc = _run(capsys, "check", "--joints", "0", "0", "0", "0", "0", "0", "--scene", str(bad))
    assert code == 2 and doc["error"]["code"] == "invalid_scene"
    assert str(bad) in doc["error"]["message"] and "shape" in doc["error"]["message"]
