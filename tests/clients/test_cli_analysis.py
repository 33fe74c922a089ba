"""CLI: feasibility (JSON, CSV, journal, structured errors), workspace and mounts."""

from __future__ import annotations

import csv
import json
import math

import pytest
import yaml

from clients.cli import main

GOALS = {"name": "cli", "goals": [
    {"id": "cup", "adl": "table_pick"},
    {"id": "far", "pose": {"position": [1.3, 0.0, 0.3], "rpy": [math.pi, 0, 0]}},
    {"id": "limit", "joints": [0, 0, 0.5, 0, 0, 0]},
]}


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_feasibility_json_csv_journal(tmp_path, capsys):
    f = tmp_path / "goals.yaml"
    f.write_text(yaml.safe_dump(GOALS))
    code, doc = run(capsys, "feasibility", str(f), "--mode", "reach", "--json", "--csv", str(tmp_path / "r.csv"),
                    "--journal", str(tmp_path / "j.jsonl"), "--seed", "2")
    assert code == 0 and doc["ok"]
    assert [r["id"] for r in doc["results"]] == ["cup", "far", "limit"]
    assert [r["reason"] for r in doc["results"]] == ["ok", "unreachable", "joint_limits"]
    assert doc["summary"]["seed"] == 2
    rows = list(csv.DictReader(open(tmp_path / "r.csv")))
    assert [r["reason"] for r in rows] == ["ok", "unreachable", "joint_limits"]
    code, again = run(capsys, "feasibility", str(f), "--mode", "reach", "--json", "--journal", str(tmp_path / "j.jsonl"), "--seed", "2")
    assert again["summary"]["resumed"] == 3 and again["summary"]["computed"] == 0


def test_feasibility_table_output(tmp_path, capsys):
    f = tmp_path / "goals.yaml"
    f.write_text(yaml.safe_dump(GOALS))
    assert main(["feasibility", str(f), "--mode", "reach"]) == 0
    out = capsys.readouterr().out
    assert "unreachable" in out and "joint_limits" in out and "feasible" in out


def test_bad_goal_file_is_a_structured_error(tmp_path, capsys):
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump({"goals": [{"id": "ok", "adl": "feed"}, {"id": "oops", "joints": [0, 0, "x", 0, 0, 0]}]}))
    code, doc = run(capsys, "feasibility", str(f), "--json")
    assert code == 2 and doc["ok"] is False
    err = doc["error"]
    assert err["code"] == "invalid_goal_file"
    assert "goals[1] (id 'oops')" in err["message"] and ("joints[2]" in err["message"] or "joints.2" in err["message"])
    code, doc = run(capsys, "feasibility", str(tmp_path / "missing.yaml"), "--json")
    assert code == 2 and doc["error"]["code"] == "invalid_goal_file"
    code, doc = run(capsys, "feasibility", "--workers", "0", "--json")
    assert code == 2


def test_workspace_and_mounts_commands(tmp_path, capsys):
    code, doc = run(capsys, "workspace", "--out", str(tmp_path / "ws"), "--samples", "800", "--voxel", "0.3",
                    "--orientations", "3", "--stow-samples", "500", "--adls", "hold_medicine", "--json")
    assert code == 0 and doc["ok"]
    assert (tmp_path / "ws" / "extents.json").is_file() and (tmp_path / "ws" / "report.html").is_file()
    assert all((tmp_path / "ws" / p.split("/")[-1]).stat().st_size > 5000 for p in doc["figures"])
    code, doc = run(capsys, "mounts", "--out", str(tmp_path / "m"), "--x", "0.18", "--y", "-0.41", "--z", "0.6", "0.7", "--mode", "reach",
                    "--adls", "table_pick", "ground_pick", "--stow-samples", "300", "--json")
    assert code == 0 and len(doc["mounts"]) == 2 and (tmp_path / "m" / "mounts.png").stat().st_size > 5000
    code, doc = run(capsys, "workspace", "--out", str(tmp_path / "ws2"), "--adls", "nope", "--json")
    assert code == 2 and doc["error"]["code"] == "unknown_adl"
