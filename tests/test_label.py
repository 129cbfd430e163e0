"""The labelling server (`jaxgrasp.label`) through its HTTP interface: what it writes the Cornell reader reads back
exactly, proposals accepted and rejected, a stale tab refused, and every bad label, path and file answered with a
clear 4xx and never a file outside the folder."""

import json
import os

import numpy as np
import pytest

pytest.importorskip("flask")

from jaxgrasp.camera_grasps import CameraFrame  # noqa: E402
from jaxgrasp.capture import CaptureWriter  # noqa: E402
from jaxgrasp.data.cornell import CornellReader  # noqa: E402
from jaxgrasp.grasp import Grasp, corners  # noqa: E402
from jaxgrasp.label.server import create_app  # noqa: E402
from jaxgrasp.label.store import MAX_GRASPS, FrameStore  # noqa: E402
from jaxgrasp.robot import CameraIntrinsics  # noqa: E402

W, H = 96, 72
K = CameraIntrinsics(100.0, 100.0, 47.5, 35.5, W, H)
PROPOSALS = [Grasp(40.0, 30.0, 0.3, 20.0, 10.0, 0.9), Grasp(70.25, 50.5, -1.2, 16.0, 8.0, 0.6)]


class FakeProposer:
    """Two fixed proposals on every frame (what a detector returns: Grasps with quality)."""

    source = "fake"

    def __call__(self, frame):
        return PROPOSALS, ""


@pytest.fixture()
def folder(tmp_path):
    writer = CaptureWriter(tmp_path / "frames")
    rng = np.random.default_rng(0)
    for _ in range(3):
        writer.save(CameraFrame(depth=rng.uniform(0.5, 0.7, (H, W)).astype(np.float32), depth_scale=None,
                                rgb=rng.integers(0, 255, (H, W, 3), dtype=np.uint8), intrinsics=K))
    return tmp_path / "frames"


@pytest.fixture()
def client(folder):
    return create_app(FrameStore(folder), FakeProposer()).test_client()


def put(client, name, body, **kw):
    return client.put(f"/api/frames/{name}", data=json.dumps(body), content_type="application/json", **kw)


def grasp(x=30.0, y=20.0, angle=0.5, width=24.0, length=12.0, **extra):
    return dict(x=x, y=y, angle=angle, width=width, length=length, **extra)


def test_what_the_page_saves_the_cornell_reader_reads_back_exactly(client, folder):
    listed = client.get("/api/frames").get_json()
    assert [f["name"] for f in listed["frames"]] == ["pcd0000", "pcd0001", "pcd0002"]
    assert listed["counts"] == {"not labelled": 3, "labelled": 0, "skipped": 0, "error": 0}
    sent = [grasp(object_id=2), grasp(60.5, 41.25, -1.1, 30.0, 9.5, object_id=0), grasp(10, 60, 1.5, 8, 4,
                                                                                        object_id=7)]
    negatives = [grasp(80, 10, 0.1, 12, 6)]
    r = put(client, "pcd0001", {"version": 0, "grasps": sent, "negatives": negatives})
    assert r.status_code == 200, r.get_json()
    saved = r.get_json()
    assert saved["version"] == 1 and saved["state"] == "labelled"
    # the reader: the same rectangles, to the bit, the ids and the negatives
    sample = CornellReader(folder).load(0)
    assert sample.name == "pcd0001" and len(CornellReader(folder)) == 1  # the unlabelled frames are no samples
    want = corners(*np.array([[g[k] for k in ("x", "y", "angle", "width", "length")] for g in sent]).T)
    np.testing.assert_array_equal(sample.rectangles, want)
    np.testing.assert_array_equal(sample.object_ids, [2, 0, 7])
    np.testing.assert_array_equal(sample.negatives, corners(80, 10, 0.1, 12, 6))
    assert sample.rgb.shape == (H, W, 3) and sample.depth.shape == (H, W)
    # a reload shows exactly what is on disk: the grasps of those rectangles
    again = client.get("/api/frames/pcd0001").get_json()
    assert again["grasps"] == saved["grasps"] and again["version"] == 1
    for got, rect, oid in zip(again["grasps"], want, [2, 0, 7]):
        g = Grasp.from_rectangle(rect)
        assert (got["x"], got["y"], got["angle"], got["width"], got["length"], got["object_id"]) == (
            g.x, g.y, g.angle, g.width, g.length, oid)
    assert client.get("/api/frames").get_json()["counts"]["labelled"] == 1
    # saving the grasps back as they were read (the page does at every change) leaves their rectangles alone
    written = (folder / "pcd0001cpos.txt").read_bytes()
    moved = dict(again["grasps"][1], x=again["grasps"][1]["x"] + 1)
    r = put(client, "pcd0001", {"version": 1, "grasps": [again["grasps"][0], moved, again["grasps"][2]],
                                "negatives": again["negatives"]})
    lines = (folder / "pcd0001cpos.txt").read_bytes().splitlines()
    assert lines[:4] == written.splitlines()[:4] and lines[8:] == written.splitlines()[8:]
    assert lines[4:8] != written.splitlines()[4:8]
    np.testing.assert_allclose(CornellReader(folder).load(0).rectangles[1], want[1] + [1, 0], atol=1e-9)
    r = put(client, "pcd0001", {"version": 2, "grasps": again["grasps"], "negatives": again["negatives"]})
    assert r.status_code == 200
    # deleting every grasp removes the frame from the data set again
    r = put(client, "pcd0001", {"version": 3, "grasps": [], "negatives": []})
    assert r.get_json()["state"] == "not labelled"
    assert not (folder / "pcd0001cpos.txt").exists() and not (folder / "pcd0001cpos_ids.txt").exists()


def test_accepted_and_rejected_proposals_become_grasps_and_negatives(client, folder):
    frame = client.get("/api/frames/pcd0000").get_json()
    assert [p["status"] for p in frame["proposals"]] == ["pending", "pending"]
    assert frame["proposals"][0]["quality"] == 0.9
    accepted = {k: frame["proposals"][0][k] for k in ("x", "y", "angle", "width", "length")}
    rejected = {k: frame["proposals"][1][k] for k in ("x", "y", "angle", "width", "length")}
    r = put(client, "pcd0000", {"version": 0, "grasps": [dict(accepted, object_id=1)], "negatives": [rejected]})
    assert [p["status"] for p in r.get_json()["proposals"]] == ["accepted", "rejected"]
    sample = CornellReader(folder).load(0)
    np.testing.assert_array_equal(sample.rectangles, PROPOSALS[0].to_rectangle()[None])
    np.testing.assert_array_equal(sample.negatives, PROPOSALS[1].to_rectangle()[None])
    assert client.get("/api/frames/pcd0000").get_json()["proposals"][1]["status"] == "rejected"  # after a reload


def test_a_second_tab_saving_an_old_version_gets_409_and_loses_nothing(client, folder):
    assert put(client, "pcd0002", {"version": 0, "grasps": [grasp(object_id=1)]}).status_code == 200
    before = (folder / "pcd0002cpos.txt").read_text()
    r = put(client, "pcd0002", {"version": 0, "grasps": [grasp(50, 50)]})  # the other tab, still at version 0
    assert r.status_code == 409
    assert "saved elsewhere" in r.get_json()["error"] and "version 1" in r.get_json()["error"]
    assert (folder / "pcd0002cpos.txt").read_text() == before
    assert put(client, "pcd0002", {"version": 1, "grasps": [grasp(50, 50)]}).status_code == 200  # after reloading


def test_skipping_a_frame_is_saved_and_needs_it_to_have_no_grasps(client):
    r = put(client, "pcd0000", {"version": 0, "skipped": True})
    assert r.status_code == 200 and r.get_json()["state"] == "skipped"
    assert client.get("/api/frames").get_json()["counts"]["skipped"] == 1
    r = put(client, "pcd0000", {"version": 1, "skipped": True, "grasps": [grasp()]})
    assert r.status_code == 400 and "a skipped frame has no grasps" in r.get_json()["error"]


BAD_LABELS = [
    ({"version": 0, "grasps": [grasp(x=float("nan"))]}, "grasps[0].x: must be a finite number"),
    ({"version": 0, "grasps": [grasp(width=float("inf"))]}, "grasps[0].width: must be a finite number"),
    ({"version": 0, "grasps": [grasp(y="20")]}, "grasps[0].y: must be a finite number, got '20'"),
    ({"version": 0, "grasps": [grasp(angle=True)]}, "grasps[0].angle: must be a finite number"),
    ({"version": 0, "grasps": [grasp(x=W)]}, "centre (96, 20) is outside the 96x72 image"),
    ({"version": 0, "grasps": [grasp(y=-0.5)]}, "is outside the 96x72 image"),
    ({"version": 0, "grasps": [grasp(width=0)]}, "grasps[0].width: 0 px, expected more than 0"),
    ({"version": 0, "grasps": [grasp(length=1e6)]}, "at most the image's diagonal"),
    ({"version": 0, "negatives": [grasp(x=-3)]}, "negatives[0]: centre (-3, 20) is outside"),
    ({"version": 0, "grasps": [grasp(object_id=-1)]}, "object_id: must be an integer 0..99"),
    ({"version": 0, "grasps": [grasp(object_id=100)]}, "object_id: must be an integer 0..99"),
    ({"version": 0, "grasps": [grasp(object_id=1.5)]}, "object_id: must be an integer 0..99"),
    ({"version": 0, "negatives": [grasp(object_id=1)]}, "negatives[0]: unknown fields ['object_id']"),
    ({"version": 0, "grasps": [grasp(colour="red")]}, "unknown fields ['colour']"),
    ({"version": 0, "grasps": [grasp()] * (MAX_GRASPS + 1)}, f"grasps: {MAX_GRASPS + 1} of them, at most"),
    ({"version": 0, "grasps": {"x": 1}}, "grasps must be a list"),
    ({"version": 0, "grasps": [[1, 2, 3, 4, 5]]}, "grasps[0]: must be an object"),
    ({"version": "0"}, "version must be the non-negative integer"),
    ({"version": -1}, "version must be the non-negative integer"),
    ({"grasps": []}, "version must be the non-negative integer"),
    ({"version": 0, "skipped": "yes"}, "skipped must be true or false"),
    ({"version": 0, "path": "../../etc/passwd"}, "unknown fields ['path']"),
    ([1, 2], "the label must be a JSON object"),
]


@pytest.mark.parametrize("body, message", BAD_LABELS, ids=[m for _, m in BAD_LABELS])
def test_bad_labels_get_a_400_that_says_what_is_wrong_and_write_nothing(client, folder, body, message):
    before = sorted(os.listdir(folder))
    r = put(client, "pcd0000", body)
    assert r.status_code == 400 and message in r.get_json()["error"], r.get_json()
    assert sorted(os.listdir(folder)) == before


def test_bodies_that_are_not_json_or_too_large_are_refused(client):
    r = client.put("/api/frames/pcd0000", data="x=1", content_type="application/x-www-form-urlencoded")
    assert r.status_code == 415 and "Content-Type: application/json" in r.get_json()["error"]
    r = client.put("/api/frames/pcd0000", data="{not json", content_type="application/json")
    assert r.status_code == 400 and "not valid JSON" in r.get_json()["error"]
    r = client.put("/api/frames/pcd0000", data=b"[" + b"0," * (1 << 20) + b"0]", content_type="application/json")
    assert r.status_code == 413


def test_no_path_leads_outside_the_folder(client, folder, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("not for the page")
    for url in ("/api/frames/../secret.txt", "/api/frames/..%2Fsecret.txt", "/api/frames/pcd0000/../../secret.txt",
                "/api/image/colour/../secret.txt", "/api/image/colour/..%2F..%2Fsecret.txt",
                "/api/image/colour/%2Fetc%2Fpasswd", "/static/../store.py", "/static/..%2Fstore.py",
                "/static/%2Fetc%2Fpasswd", "/api/frames//etc/passwd"):
        r = client.get(url)
        assert r.status_code == 404 and b"not for the page" not in r.data and b"root:" not in r.data, url
        assert "error" in r.get_json(), url
    r = put(client, "../secret", {"version": 0})
    assert r.status_code == 404 and secret.read_text() == "not for the page"
    assert client.get("/api/image/infrared/pcd0000").status_code == 404


def test_links_out_of_the_folder_and_files_that_are_not_images_are_not_served(folder, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "pcd0000r.png").write_bytes((folder / "pcd0000r.png").read_bytes())
    os.symlink(outside / "pcd0000r.png", folder / "pcd0007r.png")  # a frame whose image lives elsewhere
    os.symlink(outside, folder / "linked")  # a folder that leads outside
    (folder / "pcd0008r.png").write_text("#!/bin/sh\necho not an image\n")
    store = FrameStore(folder)
    client = create_app(store, None).test_client()
    assert store.frames["pcd0007"].images == {} and "leads outside" in store.frames["pcd0007"].refused["pcd0007r.png"]
    assert store.frames["pcd0008"].refused == {"pcd0008r.png": "not a PNG image"}
    assert "linked/pcd0000" not in store.frames  # a linked folder is not entered
    for name in ("pcd0007", "pcd0008"):
        r = client.get(f"/api/image/colour/{name}")
        assert r.status_code == 415 and r.get_json()["error"].startswith(f"frame {name} has no colour image"), name
    assert client.get("/api/image/colour/linked/pcd0000").status_code == 404
    assert put(client, "pcd0008", {"version": 0, "grasps": [grasp()]}).status_code == 415  # no size: no label
    assert not list(outside.glob("*cpos*")) and not (folder / "pcd0008cpos.txt").exists()
    assert client.get("/api/image/colour/pcd0000").data[:4] == b"\x89PNG"
    assert client.get("/api/image/depth/pcd0000").data[:4] == b"\x89PNG"


def test_a_host_header_of_another_site_is_refused(folder):
    client = create_app(FrameStore(folder), None, allowed_hosts={"127.0.0.1:8765"}).test_client()
    assert client.get("/api/frames", headers={"Host": "127.0.0.1:8765"}).status_code == 200
    r = client.get("/api/frames", headers={"Host": "rebound.example:8765"})
    assert r.status_code == 403 and "is not this server's" in r.get_json()["error"]


def test_the_page_and_its_files_are_package_data_with_no_outside_address(client):
    page = client.get("/")
    assert page.status_code == 200 and b'src="/static/label.js"' in page.data
    for name in ("label.js", "label.css"):
        text = client.get(f"/static/{name}").data.decode()
        assert "http://" not in text and "https://" not in text, name
    assert "http" not in page.data.decode().replace("http-equiv", "")


def test_the_command_starts_on_a_demo_folder_and_refuses_a_missing_one(tmp_path, monkeypatch, capsys):
    from jaxgrasp.commands import label

    assert label.main([str(tmp_path / "missing"), "--model", "none", "--no-browser"]) == 2
    assert "no such folder" in capsys.readouterr().err
    demo = label.demo_folder(tmp_path / "demo", count=2)
    assert sorted(p.name for p in demo.iterdir()) == ["pcd0000camera.json", "pcd0000d.tiff", "pcd0000r.png",
                                                      "pcd0001camera.json", "pcd0001d.tiff", "pcd0001r.png"]
    from jaxgrasp.label.proposals import default_model

    store = FrameStore(demo)
    assert default_model(store.frames.values()) == "pretrained:cbam-aspp-squeezenet-cornell-rgb"
    for p in demo.glob("*r.png"):
        p.unlink()
    assert default_model(FrameStore(demo).frames.values()) == "pretrained:squeezenet-cornell-depth"
