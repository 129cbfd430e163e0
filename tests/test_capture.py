"""Capture into a data set (`jaxgrasp.capture`, `train.live --save`, `train.ros_bag --save`): frames land in
the Cornell layout with their intrinsics, numbering continues where the folder ends, and nothing is
overwritten."""

import json

import numpy as np
import pytest
from needs import import_or_absent
from robot_fixtures import tiny_export

from jaxgrasp.camera_grasps import CameraFrame
from jaxgrasp.capture import CaptureWriter, next_number, writer_from_args
from jaxgrasp.data.images import read_depth, read_rgb
from jaxgrasp.robot import CameraIntrinsics

K = CameraIntrinsics(600.5, 601.25, 31.5, 23.5, 64, 48)


def frame(k: int, *, scale=0.001) -> CameraFrame:
    rng = np.random.default_rng(k)
    depth = rng.integers(400, 900, size=(48, 64)).astype(np.uint16)
    depth[0, :5] = 0  # holes stay holes
    return CameraFrame(depth=depth, depth_scale=scale, rgb=rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
                       intrinsics=K, stamp_ns=10**9 * k, frame_id="cam")


def test_a_kept_frame_is_its_colour_depth_in_metres_and_camera_beside_them(tmp_path):
    writer = CaptureWriter(tmp_path / "set")
    f = frame(3)
    prefix = writer.save(f)
    assert prefix.endswith("pcd0000")
    np.testing.assert_array_equal(read_rgb(prefix + "r.png"), f.rgb)
    depth = read_depth(prefix + "d.tiff")
    assert depth.dtype == np.float32 and depth.shape == (48, 64)
    np.testing.assert_array_equal(depth, (f.depth * 0.001).astype(np.float32))  # units x scale, exactly
    assert (depth[0, :5] == 0).all()
    camera = json.loads((tmp_path / "set" / "pcd0000camera.json").read_text())
    assert camera["intrinsics"] == {"fx": 600.5, "fy": 601.25, "cx": 31.5, "cy": 23.5, "width": 64, "height": 48}
    assert camera["depth_scale"] == 0.001 and camera["stamp_ns"] == 3 * 10**9 and camera["frame_id"] == "cam"
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == ["pcd0000camera.json", "pcd0000d.tiff",
                                                                     "pcd0000r.png"]  # no temporary left


def test_numbering_continues_after_the_folder_and_never_overwrites(tmp_path):
    (tmp_path / "pcd0041cpos.txt").write_text("1 2\n")  # a labelled frame of an earlier session
    (tmp_path / "pcd0007r.png").write_bytes(b"earlier")
    assert next_number(tmp_path) == 42
    writer = CaptureWriter(tmp_path)
    assert writer.save(frame(0)).endswith("pcd0042") and writer.save(frame(1)).endswith("pcd0043")
    assert (tmp_path / "pcd0007r.png").read_bytes() == b"earlier"
    # A file that appears under the next number (another capture into the folder) is left alone: the writer
    # links each file to its name only when the name is free.
    from jaxgrasp import capture

    (tmp_path / "pcd0044r.png").write_bytes(b"theirs")
    assert writer.save(frame(2)).endswith("pcd0045")
    assert (tmp_path / "pcd0044r.png").read_bytes() == b"theirs"
    with pytest.raises(FileExistsError):
        capture._write_new(tmp_path / "pcd0044r.png", lambda p: p.write_bytes(b"mine"))
    assert (tmp_path / "pcd0044r.png").read_bytes() == b"theirs" and not list(tmp_path.glob(".*tmp*"))


def test_the_policies_keep_every_nth_frame_or_one_per_interval(tmp_path):
    every = CaptureWriter(tmp_path / "every", every=3)
    kept = [every.offer(frame(k), t_s=k) is not None for k in range(8)]
    assert kept == [True, False, False, True, False, False, True, False]
    interval = CaptureWriter(tmp_path / "interval", interval_s=1.0)
    kept = [interval.offer(frame(0), t_s=t) is not None for t in (0.0, 0.5, 0.99, 1.0, 1.6, 2.05, 2.5, 3.1)]
    assert kept == [True, False, False, True, False, True, False, True]
    keys = CaptureWriter(tmp_path / "keys")
    assert [keys.offer(frame(0), t_s=k) for k in range(3)] == [None] * 3 and keys.policy.endswith("key press")
    assert len(list((tmp_path / "every").glob("*r.png"))) == 3


def test_bad_capture_flags_are_refused(tmp_path):
    with pytest.raises(ValueError, match="need --save DIR"):
        writer_from_args(None, 3, 0.0, default_every=1)
    with pytest.raises(ValueError, match="give one of them"):
        writer_from_args(str(tmp_path), 3, 1.0, default_every=1)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="is not a folder"):
        writer_from_args(str(tmp_path / "file"), 0, 0.0, default_every=1)
    assert writer_from_args(str(tmp_path / "d"), 0, 0.0, default_every=1).every == 1


def test_ros_bag_save_keeps_every_paired_frame_of_the_bag(tmp_path, capsys):
    pytest.importorskip("rosbags")
    pytest.importorskip("torch")
    from jaxgrasp.data.cornell import CornellReader
    from train.ros_bag import main

    save = tmp_path / "captured"
    args = ["--export", str(tiny_export()), "--demo-bag", str(tmp_path / "camera"), "--out",
            str(tmp_path / "grasps"), "--save", str(save), "--overwrite"]
    assert main(args) == 0
    assert "kept 3 frames (every frame) in" in capsys.readouterr().out
    assert main(args + ["--save-every", "2"]) == 0  # a second bag: numbering goes on
    assert "kept 2 frames (every 2th frame)" in capsys.readouterr().out
    names = sorted(p.name[:7] for p in save.glob("*r.png"))
    assert names == [f"pcd{k:04d}" for k in range(5)]
    from jaxgrasp.data.synthetic import generate_sample

    for k, seed in enumerate([0, 1, 2, 0, 2]):  # the demo bag's scenes, then every 2nd of them again
        depth = read_depth(save / f"pcd{k:04d}d.tiff")
        truth = np.nan_to_num(generate_sample(seed, 0).depth)
        np.testing.assert_allclose(depth, np.round(truth * 1000) / 1000, atol=1e-6)  # the bag's 16UC1 mm
    with pytest.raises(Exception, match="no pcd"):  # unlabelled: no sample of the Cornell reader yet
        CornellReader(save)


def test_live_save_on_the_software_camera_keeps_every_frame_headless(tmp_path, capsys):
    pytest.importorskip("torch")
    import_or_absent("pyrealsense2", "librealsense's software device needs it (and libusb-1.0)")
    from train.live import main

    save = tmp_path / "mine"
    args = ["--camera", "software", "--export", str(tiny_export()), "--frames", "4", "--out", str(tmp_path / "o"),
            "--save", str(save), "--software-depth-scale", "0.0005", "--threshold=-inf"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "keeping every frame in" in out and "from pcd0000 on" in out and "kept 4 frames" in out
    assert main(args[:5] + ["2"] + args[6:]) == 0
    assert "from pcd0004 on" in capsys.readouterr().out
    assert sorted(p.name for p in save.glob("*camera.json")) == [f"pcd{k:04d}camera.json" for k in range(6)]
    camera = json.loads((save / "pcd0005camera.json").read_text())
    assert camera["depth_scale"] == pytest.approx(0.0005) and camera["intrinsics"]["width"] == 640
    from jaxgrasp.data.synthetic import generate_sample

    depth = read_depth(save / "pcd0001d.tiff")  # a synthetic scene, through z16 units of 0.5 mm
    # the loop detects (and keeps) the newest frame, so which of the 3 scenes the second kept frame shows depends
    # on timing (issue 30's drop policy): the nearest one
    error = min(np.median(np.abs(depth - np.nan_to_num(generate_sample(seed, 0).depth))) for seed in range(3))
    assert error < 0.00026
