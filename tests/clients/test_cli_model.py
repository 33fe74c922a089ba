import json
import subprocess
import sys

import numpy as np
import pytest

from clients.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr().out
    lines = [l for l in out.splitlines() if l.strip()]
    assert len(lines) == 1, out  # --json prints exactly one JSON object
    return code, json.loads(lines[0])


def test_fk_zero_pose(capsys):
    code, doc = run(capsys, "fk", "--joints", "0", "0", "0", "0", "0", "0", "--json")
    assert code == 0 and doc["ok"] and doc["frame"] == "base"
    np.testing.assert_allclose(doc["pose"]["position"], [0.207, 0.0, 0.112], atol=1e-9)


def test_fk_degrees_and_mm(capsys):
    code, deg = run(capsys, "fk", "--joints", "10", "-20", "-30", "40", "50", "60", "--deg", "--mm", "--json")
    _, rad = run(capsys, "fk", "--joints", *[str(np.radians(v)) for v in (10, -20, -30, 40, 50, 60)], "--json")
    np.testing.assert_allclose(deg["pose"]["position"], rad["pose"]["position"], atol=1e-12)
    np.testing.assert_allclose(deg["pose"]["position_mm"], np.array(rad["pose"]["position"]) * 1000, atol=1e-9)


def test_ik_round_trip_through_cli(capsys):
    q = [0.3, -0.4, -1.2, 0.5, 1.0, -0.7]
    _, fk = run(capsys, "fk", "--joints", *map(str, q), "--json")
    p, quat = fk["pose"]["position"], fk["pose"]["quaternion_wxyz"]
    code, ik = run(capsys, "ik", "--position", *map(str, p), "--quaternion", *map(str, quat), "--all", "--json")
    assert code == 0
    assert any(np.allclose(s, q, atol=1e-6) for s in ik["solutions"])
    _, near = run(capsys, "ik", "--position", *map(str, p), "--quaternion", *map(str, quat), "--seed", *map(str, q), "--json")
    np.testing.assert_allclose(near["solutions"][0], q, atol=1e-6)


@pytest.mark.parametrize(
    "argv, code_word",
    [
        (["fk", "--joints", "0", "0", "0", "0", "0"], "invalid_arguments"),  # wrong number of joints
        (["fk", "--joints", "0", "0", "0", "0", "0", "nan"], "invalid_input"),
        (["fk", "--joints", "0", "0", "0", "0", "0", "abc"], "invalid_arguments"),
        (["fk", "--joints", "0", "2.5", "0", "0", "0", "0"], "joint_limits"),
        (["fk", "--joints", "0", "0", "0", "0", "0", "0", "--bogus"], "invalid_arguments"),
        (["ik", "--position", "0.3", "0", "0.2", "--quaternion", "1", "1", "0", "0"], "invalid_input"),
        (["ik", "--position", "0.3", "0", "0.2", "--rpy", "0", "0", "0", "--quaternion", "1", "0", "0", "0"], "invalid_arguments"),
        (["ik", "--position", "2.0", "0", "0.2", "--rpy", "3.1", "0", "0"], "unreachable"),
        (["nosuchcommand"], "invalid_arguments"),
    ],
)
def test_errors_are_structured(capsys, argv, code_word):
    code, doc = run(capsys, *argv, "--json")
    assert code == 2
    assert doc["ok"] is False and doc["error"]["code"] == code_word
    assert len(doc["error"]["message"]) > 10


def test_console_script_no_traceback_on_user_error():
    r = subprocess.run([sys.executable, "-m", "clients.cli", "fk", "--joints", "x"], capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr + r.stdout and "invalid_arguments" in r.stderr


def test_model_summary_lists_corrected_table(capsys):
    code, doc = run(capsys, "model", "--json")
    assert code == 0 and len(doc["dh_modified"]) == 6
    assert doc["dh_modified"][3]["alpha_rad"] == pytest.approx(-np.pi / 2)


def test_export_urdf_json_is_one_object(capsys, tmp_path):
    code, doc = run(capsys, "export-urdf", "--json")
    assert code == 0 and doc["urdf"].startswith("<?xml")
    out = tmp_path / "x.urdf"
    code, doc = run(capsys, "export-urdf", "--out", str(out), "--json")
    assert code == 0 and doc["bytes"] == len(out.read_text())
