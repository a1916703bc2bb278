"""`catfree3d annotate`'s server: edits, undo, resume, export, and failing safely (4xx, paths, revisions, hosts).

Loopback only: each test serves on 127.0.0.1 with a free port and talks to it with urllib (bounded timeouts).
"""

from __future__ import annotations

import http.client
import importlib.util
import json
import os
import shutil
import subprocess
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

if importlib.util.find_spec("fastapi") is None or importlib.util.find_spec("uvicorn") is None:
    if os.environ.get("CI"):  # CI installs the test extra, which holds the annotate extra: never skip there
        raise ImportError("the annotate extra (fastapi, uvicorn) is not installed")
    pytest.skip("the annotate extra (pip install -e '.[annotate]') is not installed", allow_module_level=True)

from catfree3d.annotate.edits import DIM_STEP, YAW_STEP_DEG, rot_y  # noqa: E402
from catfree3d.annotate.load import Inputs  # noqa: E402
from catfree3d.annotate.serve import AppServer, check_host, open_session  # noqa: E402
from catfree3d.data import load_omni3d  # noqa: E402
from catfree3d.errors import InputError  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture
def scene(tmp_path: Path) -> Path:
    """A folder with the shipped example image, its boxes and K, and a file beside the image that is not one."""
    folder = tmp_path / "images"
    folder.mkdir()
    for name in ("scene.jpg", "boxes.json", "K.json"):
        shutil.copy(EXAMPLES / name, folder / name)
    (tmp_path / "secret.txt").write_text("not for the page")
    return folder


def _open(scene: Path, out: Path):  # noqa: ANN202
    inputs = Inputs(images=[str(scene / "scene.jpg")], boxes=scene / "boxes.json", K_file=scene / "K.json")
    return open_session(inputs, out)


class Client:
    """JSON requests to a running app: ``call(method, path, body) -> (status, json)``."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")

    def call(self, method: str, path: str, body: object = None, raw: bytes | None = None) -> tuple[int, dict]:
        data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
        req = urllib.request.Request(self.url + path, data=data, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=30) as res:
                return res.status, json.loads(res.read() or b"{}")
        except urllib.error.HTTPError as err:
            return err.code, json.loads(err.read() or b"{}")

    def raw_get(self, path: str, host: str | None = None) -> tuple[int, bytes]:
        """A GET with the path sent exactly as written (no ``..`` normalisation)."""
        hostport = self.url.split("//")[1]
        conn = http.client.HTTPConnection(hostport, timeout=30)
        conn.putrequest("GET", path, skip_host=host is not None)
        if host is not None:
            conn.putheader("Host", host)
        conn.endheaders()
        res = conn.getresponse()
        body = res.read()
        conn.close()
        return res.status, body


@pytest.fixture
def served(scene: Path, tmp_path: Path):  # noqa: ANN201
    out = tmp_path / "labels.json"
    opened = _open(scene, out)
    server = AppServer(opened)
    client = Client(server.start())
    yield client, out, opened
    server.stop()
    opened.lock.close()


def _edit(client: Client, obj: int, op: str, value: object, revision: int) -> tuple[int, dict]:
    return client.call("POST", f"/api/images/0/objects/{obj}", {"revision": revision, "op": op, "value": value})


def _saved(out: Path) -> dict[int, dict]:
    return {a["id"]: a for a in json.loads(out.read_text())["annotations"]}


def test_opening_an_image_predicts_and_saves_every_object(served) -> None:
    client, out, _ = served
    status, image = client.call("GET", "/api/images/0")
    assert status == 200 and len(image["items"]) == 6
    first = image["items"][0]
    assert first["label"] == "bed" and first["depth"] == 3.71 and first["depth_source"] == "boxes file"
    assert first["center_cam"][2] == pytest.approx(3.71, abs=1e-5)
    saved = _saved(out)
    assert sorted(saved) == [o["id"] for o in image["items"]]
    assert all(a["status"] == "pending" and a["annotator_edits"] == [] for a in saved.values())
    assert load_omni3d(out).images[0].objects[0].category == "bed"  # what `catfree3d data check` reads


def test_depth_turn_and_nudges_change_the_saved_box(served) -> None:
    client, out, _ = served
    _, image = client.call("GET", "/api/images/0")
    rev, before = image["revision"], image["items"][0]
    status, r = _edit(client, before["id"], "depth", 4.5, rev)
    assert status == 200 and r["item"]["depth"] == 4.5 and r["item"]["center_cam"][2] == pytest.approx(4.5, abs=1e-5)
    moved = r["item"]
    _, r = _edit(client, moved["id"], "turn", 1, r["revision"])
    turned = r["item"]
    assert turned["center_cam"] == moved["center_cam"] and turned["dimensions"] == moved["dimensions"]
    assert np.allclose(turned["R_cam"], np.asarray(moved["R_cam"]) @ rot_y(90.0), atol=1e-5)
    _, r = _edit(client, moved["id"], "yaw", -2, r["revision"])
    assert np.allclose(r["item"]["R_cam"], np.asarray(moved["R_cam"]) @ rot_y(90.0 - 2 * YAW_STEP_DEG), atol=1e-5)
    _, r = _edit(client, moved["id"], "dim", {"axis": "h", "steps": 2}, r["revision"])
    assert r["item"]["dimensions"][1] == pytest.approx(moved["dimensions"][1] * DIM_STEP**2, rel=1e-5)
    saved = _saved(out)[moved["id"]]
    assert [e["op"] for e in saved["annotator_edits"]] == ["depth", "turn", "yaw", "dim"]
    assert saved["center_cam"] == r["item"]["center_cam"] and saved["R_cam"] == r["item"]["R_cam"]
    assert saved["model"]["depth"] == 3.71  # the model's own first box stays beside the label
    assert saved["annotator"]["turns"] == 1 and saved["annotator"]["yaw_deg"] == -2 * YAW_STEP_DEG


def test_undo_redo_and_resume(served, scene: Path, tmp_path: Path) -> None:
    client, out, opened = served
    _, image = client.call("GET", "/api/images/0")
    oid, rev = image["items"][1]["id"], image["revision"]
    _, r = _edit(client, oid, "depth", 2.0, rev)
    _, r = _edit(client, oid, "status", "accepted", r["revision"])
    status, r = client.call("POST", "/api/undo", {"revision": r["revision"]})
    assert status == 200 and _saved(out)[oid]["status"] == "pending" and _saved(out)[oid]["annotator"]["depth"] == 2.0
    status, r = client.call("POST", "/api/redo", {"revision": r["revision"]})
    assert status == 200 and _saved(out)[oid]["status"] == "accepted"
    status, r = client.call("POST", "/api/redo", {"revision": r["revision"]})
    assert status == 400 and "nothing to redo" in r["detail"]
    _, r = client.call("POST", "/api/images/0/objects", {"revision": _state(client),
                                                          "bbox2D": [400, 40, 480, 120], "label": "new"})
    new_id = r["item"]["id"]
    assert r["item"]["depth_source"] == "other objects"  # no depth map, no --depth: the image's median depth
    saved = out.read_text()
    # a second server on the same labels file is refused while the first holds it
    with pytest.raises(InputError, match="another catfree3d annotate"):
        _open(scene, out)
    opened.lock.close()
    again = _open(scene, out)  # resume: the same objects, depths, statuses and edits
    try:
        objs = {o.id: o for o in again.session.images[0].objects}
        assert objs[oid].status == "accepted" and objs[oid].depth == 2.0 and objs[new_id].label == "new"
        assert [e["op"] for e in objs[oid].edits] == ["depth", "status"]
        assert json.loads(saved)["annotations"] == json.loads(out.read_text())["annotations"]  # nothing rewritten
    finally:
        again.lock.close()


def _state(client: Client) -> int:
    return client.call("GET", "/api/state")[1]["revision"]


def test_export_holds_the_accepted_objects_and_passes_data_check(served, tmp_path: Path) -> None:
    client, out, opened = served
    _, image = client.call("GET", "/api/images/0")
    rev = image["revision"]
    for o in image["items"][:2]:
        _, r = _edit(client, o["id"], "status", "accepted", rev)
        rev = r["revision"]
    _, r = _edit(client, image["items"][2]["id"], "status", "rejected", rev)
    status, r = client.call("POST", "/api/export")
    assert status == 200 and r["annotations"] == 2
    assert [a["id"] for a in json.loads(opened.export.read_text())["annotations"]] == \
        [o["id"] for o in image["items"][:2]]
    exe = Path(sys.executable).with_name("catfree3d")
    for path in (opened.export, out):
        check = subprocess.run([str(exe), "data", "check", str(path)], capture_output=True, text=True, timeout=120)
        assert check.returncode == 0, check.stderr
    assert json.loads(check.stdout)["objects"] == 6  # the autosave: every object, the rejected one not valid3D
    assert _saved(out)[image["items"][2]["id"]]["valid3D"] is False


def test_bad_requests_get_4xx_with_a_message(served) -> None:
    client, out, _ = served
    _, image = client.call("GET", "/api/images/0")
    rev, oid = image["revision"], image["items"][0]["id"]
    before = out.read_text()
    cases = [
        (_edit(client, oid, "fly", 1, rev), 400, "unknown edit"),
        (_edit(client, oid, "depth", -1, rev), 400, "depth"),
        (_edit(client, oid, "depth", "far", rev), 400, "finite number"),
        (_edit(client, oid, "bbox", [10, 10, 5, 20], rev), 400, "x2"),
        (_edit(client, oid, "dim", {"axis": "q", "steps": 1}, rev), 400, "axis"),
        (_edit(client, oid, "status", "maybe", rev), 400, "status"),
        (_edit(client, 999, "depth", 2.0, rev), 404, "no such object"),
        (client.call("POST", f"/api/images/0/objects/{oid}", {"op": "depth", "value": 2.0}), 400, "revision"),
        (client.call("POST", "/api/images/0/objects", {"revision": rev}), 400, "bbox2D"),
        (client.call("GET", "/api/images/7"), 404, "no such image"),
        (client.call("POST", "/api/images/0/preview", {"id": oid, "depth": 0}), 400, "depth"),
        (client.call("POST", "/api/undo", {"revision": rev}), 400, "nothing to undo"),
        (client.call("POST", f"/api/images/0/objects/{oid}", raw=b"{not json"), 422, ""),
    ]
    for (status, body), want, words in cases:
        assert status == want, body
        assert isinstance(body.get("detail"), (str, list)) and words in str(body["detail"])
    assert out.read_text() == before  # nothing was changed by a bad request


def test_files_are_confined_to_the_session_images(served) -> None:
    client, _, _ = served
    status, body = client.raw_get("/files/scene.jpg")
    assert status == 200 and body == (EXAMPLES / "scene.jpg").read_bytes()
    for path in ("/files/../secret.txt", "/files/..%2Fsecret.txt", "/files/%2e%2e/secret.txt",
                 "/files/boxes.json", "/files/nothing.jpg", "/files//etc/passwd"):
        status, body = client.raw_get(path)
        assert status in (403, 404), (path, status)
        assert b"not for the page" not in body
    status, _ = client.raw_get("/api/state", host="attacker.example")  # a page of another site (DNS rebinding)
    assert status == 400


def test_two_tabs_cannot_overwrite_each_other(served) -> None:
    client, out, _ = served
    _, image = client.call("GET", "/api/images/0")
    rev, oid = image["revision"], image["items"][0]["id"]
    assert _edit(client, oid, "depth", 2.5, rev)[0] == 200  # tab 1
    status, body = _edit(client, oid, "depth", 6.0, rev)  # tab 2, loaded before tab 1 saved
    assert status == 409 and "reload" in body["detail"] and body["revision"] == rev + 1
    assert _saved(out)[oid]["annotator"]["depth"] == 2.5
    # many tabs at once, each with the revision it saw: every success is one revision, the file stays whole
    rev = _state(client)
    results: list[int] = []

    def tab(k: int) -> None:
        results.append(_edit(client, oid, "yaw", 1, rev)[0])

    threads = [threading.Thread(target=tab, args=(k,)) for k in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert sorted(results) == [200] + [409] * 5
    saved = json.loads(out.read_text())
    assert saved["info"]["revision"] == rev + 1
    assert [e["op"] for e in _saved(out)[oid]["annotator_edits"]] == ["depth", "yaw"]


def test_remote_hosts_need_allow_remote(scene: Path, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="--allow-remote"):
        check_host("0.0.0.0", allow_remote=False)
    check_host("0.0.0.0", allow_remote=True)
    for host in ("127.0.0.1", "localhost", "::1", "127.0.0.2"):
        check_host(host, allow_remote=False)
    exe = Path(sys.executable).with_name("catfree3d")
    run = subprocess.run([str(exe), "annotate", str(scene / "scene.jpg"), "--boxes", str(scene / "boxes.json"),
                          "--out", str(tmp_path / "l.json"), "--host", "0.0.0.0"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and run.stdout == ""
    assert run.stderr.startswith("error: --host 0.0.0.0: ") and "--allow-remote" in run.stderr
    assert not (tmp_path / "l.json").exists()


def test_predictor_gives_the_detectors_boxes() -> None:
    """The page's predictor (backbone features kept per image) gives what `Detector3D.predict` gives."""
    from catfree3d import Detector3D
    from catfree3d.annotate.predictor import Predictor
    from catfree3d.inputs import load_image

    objects = json.loads((EXAMPLES / "boxes.json").read_text())
    boxes = np.array([o["bbox"] for o in objects])
    depths = np.array([o["depth"] for o in objects]) * 1.2
    K = np.array(json.loads((EXAMPLES / "K.json").read_text()))
    rgb = load_image(EXAMPLES / "scene.jpg")
    want = Detector3D().predict(rgb, boxes, depths, K, samples=10, seed=0, return_proposals=True)
    predictor = Predictor(samples=10, seed=0)
    for _ in range(2):  # the second call reuses the image's features
        got = predictor.predict("scene", rgb, boxes, depths, K)
        for (best, proposals), box in zip(got, want):
            assert np.allclose(best.corners, box.bbox3D_cam, atol=1e-9) and best.confidence == box.confidence
            ranked = sorted(box.proposals, key=lambda p: -p.confidence)
            assert np.allclose([p.corners for p in proposals], [p.bbox3D_cam for p in ranked], atol=1e-9)


def test_preview_moves_the_box_and_saves_nothing(served) -> None:
    client, out, _ = served
    _, image = client.call("GET", "/api/images/0")
    before, o = out.read_text(), image["items"][0]
    status, p = client.call("POST", "/api/images/0/preview", {"id": o["id"], "depth": 5.0})
    assert status == 200 and p["center_cam"][2] == pytest.approx(5.0, abs=1e-5) and p["bbox3D_cam"] != o["bbox3D_cam"]
    assert out.read_text() == before and _state(client) == image["revision"]
    status, r = _edit(client, o["id"], "alt", 1, image["revision"])  # cycling the alternatives
    assert status == 200 and (r["item"]["alternative"] == 1) == (o["alternatives"] > 1)


def test_the_command_prints_its_address_serves_and_stops_on_ctrl_c(scene: Path, tmp_path: Path) -> None:
    import re
    import selectors
    import signal
    import time

    out = tmp_path / "labels.json"
    exe = Path(sys.executable).with_name("catfree3d")
    proc = subprocess.Popen([str(exe), "annotate", str(scene / "scene.jpg"), "--boxes", str(scene / "boxes.json"),
                             "--K", str(scene / "K.json"), "--out", str(out), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        deadline, line = time.monotonic() + 60, ""
        while "http://" not in line and time.monotonic() < deadline and proc.poll() is None:
            if sel.select(timeout=1.0):
                line += proc.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/", line)
        assert url, (line, proc.poll())
        client = Client(url.group(0))
        status, state = client.call("GET", "/api/state")
        assert status == 200 and state["images"][0]["objects"] == 6
        assert client.call("GET", "/api/images/0")[0] == 200 and len(_saved(out)) == 6
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
    stderr = proc.stderr.read()
    assert proc.returncode in (0, 130) and "Traceback" not in stderr, stderr  # 130: the usual code after Ctrl+C
    assert len(_saved(out)) == 6


def test_starting_depths_of_drawn_boxes(scene: Path, tmp_path: Path) -> None:
    """A drawn box starts at the depth map's depth, else --depth, else the 3 m default (no other objects); a depth
    map's depth is of the visible surface, so the box centre lies behind it."""
    from catfree3d.annotate.session import DEFAULT_DEPTH_M

    dmap = np.full((512, 512), 4.25)
    np.save(tmp_path / "scene.npy", dmap)
    cases = [({"depth_map": tmp_path / "scene.npy"}, 4.25, "depth map"), ({"depth": 2.5}, 2.5, "--depth"),
             ({}, DEFAULT_DEPTH_M, "default")]
    for k, (extra, depth, source) in enumerate(cases):
        opened = open_session(Inputs(images=[str(scene / "scene.jpg")], **extra), tmp_path / f"l{k}.json")
        try:
            s = opened.session
            assert s.images[0].objects == []  # no --boxes: every box is drawn
            o = s.add(0, s.revision, [100, 100, 200, 220], "chair")
            assert (o.depth, o.depth_source, o.surface) == (depth, source, source == "depth map")
            if o.surface:
                assert s.box(0, o)["center_cam"][2] > depth + 1e-3
            else:
                assert s.box(0, o)["center_cam"][2] == pytest.approx(depth, abs=1e-5)
        finally:
            opened.lock.close()
