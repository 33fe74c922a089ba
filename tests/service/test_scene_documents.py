"""Scenes over the wire are documents, not paths (docs/SECURITY.md, "Scenes over the wire").

The plan and feasibility handlers run in-process (a Server without its streamer and zenoh session;
the pool runs each task the way a worker does, with the real planner), and one real zenoh query goes
through ``adl-motion serve``. Every refusal is structured, quotes nothing from any file, answers the
same whether or not a path exists, and the service answers the next request.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from clients.cli import main
from collision_models.document import MAX_SCENE_BYTES
from core.arm import HOME
from core.scene_document import MAX_BODIES
from planner.api import Planner
from planner.scene import Scene
from service.config import Keys
from service.plan_store import PlanStore
from service.queries import guarded
from service.server import Server, ServerOptions
from service.workers import run_task

SECRET = "hunter2-s3cret-token"


class _Payload:
    def __init__(self, raw: bytes):
        self.raw = raw

    def to_bytes(self) -> bytes:
        return self.raw


class FakeQuery:
    """What a zenoh query gives a handler: key, payload, one reply."""

    def __init__(self, doc, key: str):
        self.key_expr = key
        self.payload = _Payload(doc if isinstance(doc, bytes) else json.dumps(doc).encode())
        self.replies: list[dict] = []

    def reply(self, key, payload) -> None:
        self.replies.append(json.loads(payload))

    def drop(self) -> None:
        pass


class InlinePool:
    """The worker pool's contract (``submit(kind, doc, callback)``), running each task as a worker
    does (``service.workers.run_task``) on one real Planner, synchronously."""

    def __init__(self):
        self.planner = Planner()
        self.submitted: list[dict] = []

    def submit(self, kind, doc, callback):
        self.submitted.append(doc)
        callback(run_task(self.planner, kind, doc))


@pytest.fixture(scope="module")
def pool():
    return InlinePool()


class NoArm:
    """The streamer's answer when no arm controller is connected: plans start at HOME."""

    def arm_start(self, arm_id, for_execute: bool):
        return {"ok": False, "error": {"code": "arm_absent", "message": "no arm controller is connected"}}


def _server(pool, scenes_dir: Path | None = None) -> Server:
    srv = Server.__new__(Server)  # the handlers only: no streamer process, no zenoh session
    srv.streamer = NoArm()
    srv.dask = None
    srv.opts = ServerOptions(scenes_dir=None if scenes_dir is None else str(scenes_dir.resolve()))
    srv.keys = Keys(srv.opts.arm)
    srv.store = PlanStore(max_plans=8)
    srv.pool = pool
    srv.requests = 0
    return srv


def _ask(srv: Server, doc, kind: str = "plan") -> dict:
    key = srv.keys.plan if kind == "plan" else srv.keys.feasibility
    handler = srv._plan if kind == "plan" else srv._feasibility
    q = FakeQuery(doc, key)
    guarded(key, handler)(q)
    assert len(q.replies) == 1
    return q.replies[0]


def _no_leak(reply: dict, *secrets: str) -> None:
    text = json.dumps(reply)
    for s in (SECRET, "api_key", "root:", "_apt", *secrets):
        assert s not in text, text


JOINTS = {"joints": [0.3, -0.4, -0.9, 0.0, 1.3, 0.0], "seed": 1}


@pytest.fixture()
def scenes(tmp_path):
    """A scenes directory (one good export, one file with secrets) next to files it must not reach."""
    d = tmp_path / "scenes"
    d.mkdir()
    (d / "clinic.json").write_text(json.dumps(Scene.load("default").export("base"), indent=1))
    (d / "secrets.yaml").write_text(f"extends: default\napi_key: {SECRET}\n")
    outside = tmp_path / "private.json"
    outside.write_text(json.dumps({"api_key": SECRET}))
    (d / "link_out.json").symlink_to(outside)
    return d


def _ok_after(srv, pool):
    """The service still answers: an inline scene document plans."""
    doc = Scene.load("default").export("base")
    r = _ask(srv, {**JOINTS, "scene": doc})
    assert r["ok"], r
    assert r["scene"].startswith("document:default@")


@pytest.mark.parametrize("scene", ["/etc/shadow", "/etc/passwd", "../../../../etc/hostname", "/no/such/file.json",
                                   "clinic.json"])
def test_without_scenes_dir_no_path_is_opened_or_probed(pool, scene):
    srv = _server(pool)
    before = len(pool.submitted)
    r = _ask(srv, {**JOINTS, "scene": scene})
    assert r["ok"] is False and r["error"]["code"] == "scene_path_refused"
    assert r["error"]["detail"] == {"field": "scene", "reason": "paths_not_allowed"}
    assert scene not in r["error"]["message"]
    _no_leak(r)
    assert len(pool.submitted) == before  # refused before any worker saw it
    # the same answer whether the file exists or not: nothing to probe
    other = _ask(srv, {**JOINTS, "scene": "/definitely/missing.yaml"})
    assert {k: v for k, v in other["error"].items()} == r["error"]


def test_scenes_dir_allows_its_own_files_only(pool, scenes, tmp_path):
    srv = _server(pool, scenes)
    cases = {
        "absolute": str(tmp_path / "private.json"),
        "dotdot": "../private.json",
        "symlink_out": "link_out.json",
        "etc": "/etc/passwd",
        "dotdot_missing": "../nothing_here.json",
    }
    replies = {}
    for name, scene in cases.items():
        r = _ask(srv, {**JOINTS, "scene": scene})
        assert r["ok"] is False and r["error"]["code"] == "scene_path_refused", (name, r)
        assert r["error"]["detail"]["reason"] == "outside_scenes_dir", (name, r)
        _no_leak(r, str(tmp_path))
        replies[name] = r["error"]
    assert replies["dotdot"] == replies["dotdot_missing"]  # existence outside the directory cannot be probed
    # a file inside plans; the reply names the real path inside the directory
    r = _ask(srv, {**JOINTS, "scene": "clinic.json"})
    assert r["ok"], r
    assert r["scene"] == str((scenes / "clinic.json").resolve())
    _ok_after(srv, pool)


def test_a_file_with_secrets_is_refused_by_field_and_line(pool, scenes):
    srv = _server(pool, scenes)
    r = _ask(srv, {**JOINTS, "scene": "secrets.yaml"})
    assert r["ok"] is False and r["error"]["code"] == "invalid_scene"
    d = r["error"]["detail"]
    assert d["field"] == "(document)" and d["line"] == 2 and d["frame"] == "wheelchair"
    _no_leak(r)
    _ok_after(srv, pool)


def test_yaml_alias_bomb_is_refused_at_the_first_alias(pool, scenes):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 12):  # 9**12 strings if expanded
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    (scenes / "bomb.yaml").write_text("\n".join(lines) + "\n")
    srv = _server(pool, scenes)
    r = _ask(srv, {**JOINTS, "scene": "bomb.yaml"})
    assert r["ok"] is False and r["error"]["code"] == "invalid_scene"
    assert r["error"]["detail"]["line"] == 2 and "aliases are not accepted" in r["error"]["message"]
    _no_leak(r, "lol")
    _ok_after(srv, pool)


def test_huge_documents_are_refused(pool, scenes):
    srv = _server(pool, scenes)
    body = {"name": "b", "shape": "sphere", "size": [0.01], "pose": {"position": [2.0, 0.0, 0.0], "rpy": [0, 0, 0]}}
    many = {"frame": "base", "bodies": [{**body, "name": f"b{i}"} for i in range(MAX_BODIES + 1)]}
    r = _ask(srv, {**JOINTS, "scene": many})
    assert r["error"]["code"] == "invalid_request" and r["error"]["detail"]["errors"][0]["field"] == "scene.bodies"
    big = {**JOINTS, "scene": {"frame": "base", "bodies": [], "description": "x" * 1000, "name": "n" * (2 << 20)}}
    r = _ask(srv, big)
    assert r["error"]["code"] == "request_too_large"
    (scenes / "huge.json").write_text(json.dumps({"frame": "base", "bodies": [], "pad": " " * MAX_SCENE_BYTES}))
    r = _ask(srv, {**JOINTS, "scene": "huge.json"})
    assert r["error"]["code"] == "invalid_scene" and "larger than" in r["error"]["message"]
    _ok_after(srv, pool)


def test_bad_inline_document_names_the_field(pool):
    srv = _server(pool)
    doc = Scene.load("default").export("base")
    doc["bodies"][3]["size"] = [0.1]
    r = _ask(srv, {**JOINTS, "scene": doc})
    assert r["error"]["code"] == "invalid_request"
    assert r["error"]["detail"]["errors"][0]["field"] == "scene.bodies[3].size"


def test_feasibility_goals_get_the_same_gate(pool, scenes):
    srv = _server(pool)
    r = _ask(srv, {"goals": [{"joints": list(HOME)}, {"joints": list(HOME), "scene": "/etc/passwd"}]}, "feasibility")
    assert r["error"]["code"] == "scene_path_refused" and r["error"]["detail"]["field"] == "goals[1].scene"
    _no_leak(r)


def test_one_real_zenoh_query(tmp_path, scenes, capsys):
    """``serve --scenes-dir`` on loopback: the refusals come back over zenoh and the service keeps answering."""
    from clients.client import ServiceError
    from harness.procs import FAKE, free_port, ready_client, spawn, terminate

    port = free_port()
    proc = spawn(["serve", "--listen", f"tcp/127.0.0.1:{port}", "--planner-factory", FAKE,
                  "--scenes-dir", str(scenes)], tmp_path / "serve.log")
    try:
        with ready_client(port, arm=False, timeout=60) as c:
            for scene in ("/etc/shadow", "../private.json", "link_out.json"):
                with pytest.raises(ServiceError) as e:
                    c.plan({**JOINTS, "scene": scene})
                assert e.value.code == "scene_path_refused"
                _no_leak(e.value.doc)
            assert c.plan({**JOINTS, "scene": "clinic.json"})["ok"]
        # the CLI, run by the local user, sends their own file (outside the scenes dir) as the document
        mine = tmp_path / "mine.yaml"
        mine.write_text("extends: table\nname: my_table\n")
        code = main(["plan", "--service", f"tcp/127.0.0.1:{port}", "--goal-joints", *map(str, JOINTS["joints"]),
                     "--scene", str(mine), "--json"])
        doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert code == 0 and doc["ok"], doc
        assert proc.poll() is None
    finally:
        terminate(proc)


def test_an_edited_scene_file_is_a_new_world(pool, scenes):
    """Neither the plan store nor the worker's planner answers for the file as it was."""
    srv = _server(pool, scenes)
    assert _ask(srv, {**JOINTS, "scene": "clinic.json"})["ok"]
    path = scenes / "clinic.json"
    doc = json.loads(path.read_text())
    tcp = pool.planner.fk(JOINTS["joints"], link="tcp")["pose"]["position"]  # base frame, as the file
    doc["bodies"].append({"name": "new_box", "shape": "sphere", "size": [0.08],
                          "pose": {"position": tcp, "rpy": [0, 0, 0]}})
    st = path.stat()
    path.write_text(json.dumps(doc))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    r = _ask(srv, {**JOINTS, "scene": "clinic.json"})
    assert r["ok"] is False and not r.get("cached"), r
    assert "new_box" in json.dumps(r), r  # refused for the new body
