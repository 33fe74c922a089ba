"""The CLI's plain output for a person: rich tables with units, no Python reprs, at most 80 columns;
and one error format on stderr with exit code 2 for every user mistake.

Commands run in-process (the machine is slow); rich renders to the captured stdout at COLUMNS=80.
The numbers in the tables are checked against the JSON reply of the same command (SI), converted
independently here (mm, degrees).
"""

from __future__ import annotations

import json
import math
import re
import socket

import numpy as np
import pytest
import yaml

from clients.cli import WIDTH, main

REPRS = ("'ok': True", "'ok': False", "np.float64", "array(", "{'", "':", "None,")
SCIENTIFIC = re.compile(r"\d\.\d+e[-+]\d\d")
NEGATIVE_ZERO = re.compile(r"(?<![\w.])-0(\.0+)?(?![\w.])")  # "-0.0": a rounding noise shown as a sign


@pytest.fixture(autouse=True)
def _eighty_columns(monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    monkeypatch.delenv("ADL_MOTION_DEBUG", raising=False)


def plain(capsys, *argv) -> tuple[int, str, str]:
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def as_json(capsys, *argv) -> dict:
    code = main([*argv, "--json"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    return json.loads(out[-1])


def _one_decimal(v: float) -> str:
    """As a person writes it: one decimal, and 0.0 (not -0.0) for what rounds to zero."""
    text = f"{v:.1f}"
    return "0.0" if text == "-0.0" else text


def assert_readable(text: str, *units: str) -> None:
    assert text.strip(), "no output"
    for r in REPRS:
        assert r not in text, f"a Python repr {r!r} in:\n{text}"
    assert not SCIENTIFIC.search(text), f"scientific notation in:\n{text}"
    assert not NEGATIVE_ZERO.search(text), f"a negative zero in:\n{text}"
    wide = [ln for ln in text.splitlines() if len(ln) > WIDTH]
    assert not wide, f"{len(wide)} lines wider than {WIDTH} columns, e.g. {wide[0]!r}"
    for u in units:
        assert u in text, f"unit {u!r} missing in:\n{text}"


def test_fk_table_in_mm_and_degrees_matches_the_json(capsys):
    q = ["0.3", "-0.4", "-0.9", "0.2", "1.1", "-0.5"]
    code, out, _ = plain(capsys, "fk", "--joints", *q)
    assert code == 0
    assert_readable(out, "[mm]", "[deg]")
    doc = as_json(capsys, "fk", "--joints", *q)
    for v in doc["pose"]["position"]:
        assert f"{v * 1000:.1f}" in out
    for v in doc["pose"]["rpy"]:
        assert _one_decimal(math.degrees(v)) in out
    # the zero pose: no "-0.0" and no 3.6e-17
    code, out, _ = plain(capsys, "fk", "--joints", "0", "0", "0", "0", "0", "0")
    assert_readable(out, "[mm]")


def test_ik_all_lists_solutions_in_degrees_and_summarises_turn_equivalents(capsys):
    args = ("ik", "--position", "0.3", "0.1", "0.2", "--all")
    code, out, _ = plain(capsys, *args)
    assert code == 0
    assert_readable(out, "[deg]")
    doc = as_json(capsys, *args)
    n_turns = sum(len(e) for e in doc["equivalent_turns"])
    assert n_turns > len(doc["solutions"])  # the case the summary is for
    rows = [ln for ln in out.splitlines() if re.match(r"^\W*\d+\W+-?\d+\.\d", ln)]
    assert len(rows) == len(doc["solutions"]), "turn-equivalents are summarised, not listed"
    assert f"{n_turns} turn-equivalents" in out
    for s in doc["solutions"]:
        assert all(_one_decimal(math.degrees(v)) in out for v in s)


def test_ik_defaults_the_orientation_like_plan(capsys):
    """No --rpy: the tool pointing down, as `plan --goal-position`."""
    a = as_json(capsys, "ik", "--position", "0.3", "0.1", "0.2")
    b = as_json(capsys, "ik", "--position", "0.3", "0.1", "0.2", "--rpy", "180", "0", "0", "--deg")
    np.testing.assert_allclose(a["solutions"], b["solutions"], atol=1e-9)


@pytest.mark.parametrize("argv, units", [
    (["model"], ("[mm]", "[deg]", "[kg]", "[N·m]")),
    (["scenes"], ()),
    (["adls"], ()),
    (["check", "--joints", "0", "-0.5", "-1", "0", "1.5", "0"], ("mm",)),
    (["export-scene", "--scene", "default"], ("[mm]",)),
])
def test_tables_are_readable_and_fit_80_columns(capsys, argv, units):
    code, out, err = plain(capsys, *argv)
    assert code == 0, err
    assert_readable(out, *units)


def test_commands_that_write_a_file_name_it(capsys, tmp_path):
    for argv, path in ((["export-urdf", "--out", str(tmp_path / "a.urdf")], tmp_path / "a.urdf"),
                       (["export-scene", "--out", str(tmp_path / "w.json")], tmp_path / "w.json"),
                       (["scene", "--out", str(tmp_path / "s.png")], tmp_path / "s.png"),
                       (["plan", "--goal-joints", "0.3", "-0.5", "-1", "0", "1.5", "0", "--out", str(tmp_path / "t.json")],
                        tmp_path / "t.json")):
        code, out, err = plain(capsys, *argv)
        assert code == 0, err
        assert path.exists() and str(path) in out.replace("\n", ""), out
        assert_readable(out)


def test_plan_table_has_units_and_matches_the_json(capsys):
    args = ("plan", "--goal-joints", "0.3", "-0.5", "-1", "0", "1.5", "0")
    code, out, _ = plain(capsys, *args)
    assert code == 0
    assert_readable(out, "[s]", "[kg]", "[N·m]", "[mm]", "[mm/s]", "[ms]")
    doc = as_json(capsys, *args)
    assert f"{doc['duration_s']:.2f} s" in out
    assert f"{doc['min_clearance_m'] * 1000:.0f} mm" in out
    seg = doc["segments"][0]
    assert f"{seg['max_tcp_speed_mps'] * 1000:.0f}" in out


def test_an_adls_plan_table_wraps_only_its_labels(capsys):
    """At 80 columns only a long segment label wraps: each number, each kind and each stage's time stays
    whole on its line."""
    code, out, _ = plain(capsys, "plan", "--adl", "door_open", "--seed", "1")
    assert code == 0
    assert_readable(out)
    doc = as_json(capsys, "plan", "--adl", "door_open", "--seed", "1")
    rows = [ln for ln in out.splitlines() if ln.startswith("│")]
    for seg in doc["segments"]:
        row = next(r for r in rows if f" {seg['kind']} " in r and f" {seg['duration_s']:.2f} " in r)
        assert f" {seg['max_tcp_speed_mps'] * 1000:.0f} " in row and f" {seg['payload_kg']:g} " in row
    assert "…" not in out
    stage_line = next(ln for ln in out.splitlines() if ln.startswith("  ik "))
    for k, v in doc["timing_ms"].items():
        if k != "total":
            assert re.search(rf"\b{k} \d+", stage_line), (k, stage_line)


def test_scene_draws_the_arm_at_home_by_default(capsys, tmp_path):
    from core.arm import HOME

    doc = as_json(capsys, "scene", "--out", str(tmp_path / "s.png"))
    np.testing.assert_allclose(doc["joints"], HOME)
    assert doc["min_clearance_m"] > 0 and not doc["collision"]


def test_feasibility_rows_fit_80_columns(capsys, tmp_path):
    f = tmp_path / "g.yaml"
    f.write_text(yaml.safe_dump({"name": "cli", "goals": [
        {"id": "cup", "adl": "table_pick"},
        {"id": "far", "pose": {"position": [1.3, 0.0, 0.3], "rpy": [math.pi, 0, 0]}}]}))
    code, out, err = plain(capsys, "feasibility", str(f), "--mode", "reach")
    assert code == 0
    assert_readable(out)
    rows = [ln for ln in out.splitlines() if "feasible" in ln and ("cup" in ln or "far" in ln)]
    assert len(rows) == 2, out  # one line per goal, no wrapping
    # progress when stderr is not a terminal: a line per goal with elapsed time
    assert len(re.findall(r"feasibility \d/2 .*\(\d+ s\)", err)) == 2, err


# -- errors ------------------------------------------------------------------------------------

ERROR_LINE = re.compile(r"^error: ([a-z_]+): (.+)$")


def error_of(capsys, *argv) -> tuple[int, str, list[str], dict]:
    """(exit code, error code, stderr lines, the --json error document) of a command expected to fail."""
    code = main(list(argv))
    err = capsys.readouterr().err.strip().splitlines()
    m = ERROR_LINE.match(err[0]) if err else None
    assert m, f"first stderr line is not `error: <code>: <message>`: {err}"
    assert err[-1].startswith("fix: ") and len(err[-1]) > 10, err
    jcode = main([*argv, "--json"])
    cap = capsys.readouterr()
    doc = json.loads(cap.out.strip().splitlines()[-1])
    assert jcode == code and doc["ok"] is False and doc["error"]["code"] == m.group(1)
    assert ERROR_LINE.match(cap.err.splitlines()[0])  # the same lines on stderr with --json
    return code, m.group(1), err, doc


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_service_is_a_user_mistake_naming_endpoint_and_flag(capsys):
    ep = f"tcp/127.0.0.1:{free_port()}"
    for flag in ("--service", "--connect"):
        code, kind, err, doc = error_of(capsys, "plan", "--adl", "table_pick", flag, ep)
        assert code == 2 and kind == "service_unavailable"
        assert ep in err[0] and "--service" in err[-1]
        assert ".rs" not in "\n".join(err), "no zenoh internals"
        assert doc["error"]["detail"]["endpoint"] == ep


@pytest.mark.parametrize("argv, flag", [
    (["plan", "--adl", "table_pick", "--service", "127.0.0.1:7447"], "--service"),
    (["plan", "--adl", "table_pick", "--service", "tcp/127.0.0.1"], "--service"),
    (["sim-arm", "--connect", "tcp/localhost:99999"], "--connect"),
    (["serve", "--listen", "tpc/127.0.0.1:7447"], "--listen"),
    (["ui", "--connect", "localhost"], "--connect"),
    (["router", "--listen", "router:7447"], "--listen"),
])
def test_endpoint_syntax_is_validated(capsys, argv, flag):
    code, kind, err, _ = error_of(capsys, *argv)
    assert (code, kind) == (2, "invalid_endpoint")
    assert flag in err[0] and "tcp/127.0.0.1:7447" in err[-1]


def test_degrees_without_deg_get_a_hint(capsys):
    for argv in (["fk", "--joints", "0", "90", "0", "0", "0", "0"],
                 ["check", "--joints", "0", "-30", "-60", "0", "90", "0"],
                 ["plan", "--goal-joints", "0", "-30", "-60", "0", "90", "0"]):
        code, kind, err, doc = error_of(capsys, *argv)
        assert (code, kind) == (2, "joint_limits")
        assert any(ln.startswith("hint:") and "--deg" in ln for ln in err), err
        assert "--deg" in doc["error"]["hint"]
    # in range: no hint
    code, kind, err, _ = error_of(capsys, "fk", "--joints", "0", "2.5", "0", "0", "0", "0")
    assert kind == "joint_limits" and not any(ln.startswith("hint:") for ln in err)


def test_millimetres_without_mm_get_a_hint(capsys):
    code, kind, err, _ = error_of(capsys, "ik", "--position", "300", "100", "200")
    assert (code, kind) == (2, "unreachable")
    assert any(ln.startswith("hint:") and "--mm" in ln for ln in err), err
    code, kind, err, _ = error_of(capsys, "plan", "--goal-position", "400", "0", "300")
    assert code == 2 and any("--mm" in ln for ln in err), err
    # the same numbers with --mm are a plain, reachable goal
    assert as_json(capsys, "ik", "--position", "300", "100", "200", "--mm")["ok"] is True


@pytest.mark.parametrize("argv, kind", [
    (["fk", "--joints", "0", "0", "0"], "invalid_arguments"),
    (["fk", "--joints", "0", "0", "0", "0", "0", "x"], "invalid_arguments"),
    (["nosuchcommand"], "invalid_arguments"),
    (["plan"], "invalid_arguments"),
    (["ik", "--position", "0.3", "0", "0.2", "--rpy", "0", "0", "0", "--quaternion", "1", "0", "0", "0"], "invalid_arguments"),
    (["feasibility", "--workers", "0"], "invalid_arguments"),
    (["plan", "--adl", "no_such_adl"], None),
    (["scene", "--out", "x.jpg"], None),
    (["check", "--joints", "0", "0", "0", "0", "0", "0", "--attached", "anvil"], None),
    (["plan", "--goal-joints", "0", "1.2", "-0.3", "0", "0", "0"], "collision"),  # infeasible (goal in the seat): the same format, not "collision: ..."
])
def test_every_mistake_has_the_one_error_format_and_exit_2(capsys, argv, kind):
    code, got, err, _ = error_of(capsys, *argv)
    assert code == 2
    if kind is not None:
        assert got == kind
    assert "Traceback" not in "\n".join(err)


def test_paper_comparison_table_fits_and_names_its_file(capsys, tmp_path):
    from planner.adl_catalog import FEASIBLE_IN_PAPER

    out_md = tmp_path / "scratch" / "paper.md"
    code, out, err = plain(capsys, "paper-comparison", "--out", str(out_md))
    assert code == 0, err
    assert_readable(out, "[cm]", "[N·m]", "[J]")
    assert out_md.exists() and str(out_md) in out.replace("\n", "")
    rows = [ln for ln in out.splitlines() if any(f" {a} " in ln for a in FEASIBLE_IN_PAPER)]
    assert len(rows) == len(FEASIBLE_IN_PAPER), out
