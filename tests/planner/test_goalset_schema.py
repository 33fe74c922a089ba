"""Goal-set files are validated once, by the pydantic schema of core/requests.py (``GoalSetDoc``), with
the goal file's structured error: code ``invalid_goal_file``, the file, the entry (index and id) and the
field, a problem and a fix (the cases below, checked by tests/planner/test_feasibility.py). The checks
that need the catalog or the file as a whole (ADL ids, mount names, unique ids, grid size) follow,
with the same error."""

from __future__ import annotations

import math

from core.requests import GoalSetDoc, validate
from planner.feasibility import load_goal_set

DOWN = [math.pi, 0, 0]
GRID = {"x": [0.3, 0.5, 2], "y": 0.0, "z": 0.8}
# Bad goal files the schema refuses: (document, entry, field); test_feasibility.py loads each as a file.
SCHEMA_CASES = [
    ([1, 2], None, "<top>"),
    ({"goals": [{"id": "a", "adl": "feed"}], "colour": 1}, None, "colour"),
    ({"goals": [{"id": "a", "adl": "feed"}], "seed": -1}, None, "seed"),
    ({"goals": [{"id": "a", "adl": "feed"}], "mode": "fly"}, None, "mode"),
    ({"goals": []}, None, "goals"),
    ({"defaults": {"adl": "feed"}}, None, "defaults.adl"),
    ({"sweep": {"payload_kg": []}}, None, "sweep.payload_kg"),
    ({"mounts": {"low": {"position": [0.2, -0.4]}}}, None, "mounts.low.position"),
    ({"goals": [5]}, "goals[0]", "<entry>"),
    ({"goals": [{"id": "a", "adl": "feed", "pose": {"position": [0, 0, 0], "rpy": DOWN}}]}, "goals[0] (id 'a')", "<goal>"),
    ({"goals": [{"id": "", "adl": "feed"}]}, "goals[0] (id '')", "id"),
    ({"goals": [{"id": "a", "pose": {"position": [0.3, 0, 0.2]}}]}, "goals[0] (id 'a')", "pose"),
    ({"goals": [{"id": "a", "adl": "feed", "payload_kg": [0.5, -2]}]}, "goals[0] (id 'a')", "payload_kg[1]"),
    ({"goals": [{"id": "a", "adl": "feed", "mount": {"position": [0.2, -0.4, 0.6], "side": "up"}}]}, "goals[0] (id 'a')", "mount.side"),
    ({"goals": [{"id": "a", "adl": "feed", "time_budget_s": 0}]}, "goals[0] (id 'a')", "time_budget_s"),
    ({"goals": [{"id": "g", "grid": {**GRID, "frame": "moon"}}]}, "goals[0] (id 'g')", "grid.frame"),
    ({"goals": [{"id": "g", "grid": {**GRID, "x": {"start": 0.1, "stop": 0.5}}}]}, "goals[0] (id 'g')", "grid.x"),
    ({"goals": [{"id": "g", "grid": {**GRID, "y": [0, 1, 0]}}]}, "goals[0] (id 'g')", "grid.y"),
    ({"goals": [{"id": "g", "grid": {**GRID, "orientations": [{"rpy": DOWN, "quaternion_wxyz": [1, 0, 0, 0]}]}}]},
     "goals[0] (id 'g')", "grid.orientations[0]"),
    ({"goals": [{"id": "g", "grid": {"x": [0, 1, 1000], "y": [0, 1, 1000], "z": 0.5}}]}, "goals[0] (id 'g')", "grid"),
    ({"goals": [{"id": "a", "adl": "feed", "mount": ["default", "nowhere"]}]}, "goals[0] (id 'a')", "mount[1]"),
]


def test_the_schema_accepts_what_the_documentation_shows():
    doc = {"name": "bottle-weights", "seed": 1, "mounts": {"high": {"position": [0.18, -0.41, 0.70]}},
           "sweep": {"mount": ["default", "high"]},
           "goals": [{"id": "floor", "adl": "ground_pick", "payload_kg": [0.5, 2.0, 4.5]},
                     {"id": "face", "pose": {"position": [0.45, -0.05, 1.20], "rpy": [0, 1.5708, 3.1416]},
                      "frame": "wheelchair", "user_size": ["p05", "p95"]},
                     {"id": "stretched", "joints": [-1.5708, 1.0, -2.0, 0, 0, 0], "payload_kg": 4.9},
                     {"id": "reach", "grid": {"frame": "wheelchair", "x": [0.2, 0.8, 7], "y": [-0.9, -0.1, 9],
                                              "z": {"start": 0.2, "stop": 1.4, "step": 0.1}}}]}
    validate(GoalSetDoc, doc)
    gs = load_goal_set(doc)
    # floor: 3 payloads x 2 mounts; face: 2 sizes x 2 mounts; stretched: 2 mounts; reach: 7 * 9 * 13 positions x 2 mounts
    assert len(gs.jobs) == 6 + 4 + 2 + 7 * 9 * 13 * 2
    assert {j.request["payload_kg"] for j in gs.jobs if j.id.startswith("floor")} == {0.5, 2.0, 4.5}
