"""jaxgrasp.detect / jaxgrasp.frames and train.predict: one camera frame in, full-frame grasps out, the same
through JAX and through a torch export (which runs without JAX), with clear errors for frames it cannot take.

Only the tests of an export need torch (they skip without it, or with a torch that fails to import: the `tiny`
fixture and `_needs_torch`); the rest needs numpy and JAX."""

import json
import math
import pathlib
import subprocess
import sys

import cv2
import jax
import numpy as np
import pytest

from jaxgrasp import models
from jaxgrasp.checkpoint import save_variables
from jaxgrasp.data.images import write_depth
from jaxgrasp.data.synthetic import generate_sample
from jaxgrasp.decode import decode_distance
from jaxgrasp.detect import GraspDetector, grasps_to_json
from jaxgrasp.export_runtime import ExportError
from jaxgrasp.frames import FrameError, InputSpec, read_depth_file

REPO = pathlib.Path(__file__).resolve().parents[1]
from tiny_nets import NETWORK, tiny_variables  # noqa: E402

CONFIG = {"use_depth": True, "use_rgb": False, "input_size": 64, "crop_size": 200, "crop": "centre"}
SCALE = 200 / 64  # frame pixels per input pixel
ALL_PEAKS = dict(threshold=-math.inf)  # a random net's quality sits near 0: decode its peaks regardless




@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    directory = tmp_path_factory.mktemp("detect") / "tiny.ckpt"
    save_variables(directory, tiny_variables(), NETWORK, config=CONFIG)
    return directory


def _needs_torch():
    """torch, or a skip where it is missing or fails to import (an export test's first line)."""
    torch = pytest.importorskip("torch", exc_type=ImportError)
    torch.set_num_threads(2)
    return torch


@pytest.fixture(scope="module")
def tiny(tiny_ckpt):
    """(checkpoint dir, its torch export result); skips without torch."""
    _needs_torch()
    from jaxgrasp import export

    return tiny_ckpt, export.export_checkpoint(tiny_ckpt, "torch")


@pytest.fixture(scope="module")
def jax_detector(tiny_ckpt):
    return GraspDetector.from_checkpoint(tiny_ckpt, **ALL_PEAKS)


@pytest.fixture(scope="module")
def scene():
    return generate_sample(0, 0)  # 640x480 depth in metres and RGB


def _assert_same_grasps(a, b):
    assert len(a) == len(b) >= 2
    for g, h in zip(a, b):
        assert abs(g.x - h.x) <= 1.0 and abs(g.y - h.y) <= 1.0
        assert abs(g.angle - h.angle) < 1e-3 and abs(g.width - h.width) < 1e-2 and abs(g.quality - h.quality) < 1e-4


def test_jax_and_torch_export_give_the_same_grasps(tiny, jax_detector, scene):
    ckpt, exported = tiny
    by_jax = jax_detector.detect(depth=scene.depth, rgb=scene.rgb, max_grasps=5)
    by_torch = GraspDetector.from_export(exported.path, **ALL_PEAKS).detect(depth=scene.depth, max_grasps=5)
    _assert_same_grasps(by_jax, by_torch)
    assert [g.quality for g in by_jax] == sorted((g.quality for g in by_jax), reverse=True)
    # full-frame pixels: every centre inside the 200-px centre crop of the 640x480 frame
    assert all(220 - 1 <= g.x <= 420 and 140 - 1 <= g.y <= 340 for g in by_jax)
    assert abs(by_jax[0].width - 0.2 * 150 * SCALE) < 0.35 * 150 * SCALE  # width bias 0.2 -> ~94 px, not ~30


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_jax_torchscript_and_onnx_exports_detect_the_same_grasps(fmt, tiny_ckpt, jax_detector, scene):
    """GraspDetector.from_export on a TorchScript and an ONNX export of the checkpoint: the grasps of the JAX
    detector on the same frame (centres within a pixel, angle, width and quality within float rounding)."""
    _needs_torch()
    if fmt == "onnx":
        pytest.importorskip("onnxruntime", reason="onnxruntime not installed (pip install 'jaxgrasp[onnx]')")
    from jaxgrasp import export

    exported = export.export_checkpoint(tiny_ckpt, fmt)  # next to the checkpoint: tiny.torchscript.pt, tiny.onnx
    detector = GraspDetector.from_export(exported.path, **ALL_PEAKS)
    assert detector.source == f"{exported.path} ({fmt})" and detector.spec == jax_detector.spec
    by_export = detector.detect(depth=scene.depth, max_grasps=5)
    _assert_same_grasps(jax_detector.detect(depth=scene.depth, max_grasps=5), by_export)  # two or more


def test_export_detects_in_a_process_without_jax(tiny, jax_detector, scene, tmp_path):
    """The printed snippet and GraspDetector.from_export run with no JAX module ever imported."""
    ckpt, exported = tiny
    np.save(tmp_path / "depth.npy", scene.depth)
    code = exported.snippet + f"""
import json, sys, numpy as np
from jaxgrasp.detect import GraspDetector, grasps_to_json
grasps = GraspDetector.from_export({str(exported.path)!r}, threshold=-float("inf")).detect(
    depth=np.load({str(tmp_path / 'depth.npy')!r}), max_grasps=5)
jax = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "flax", "orbax"))
print(json.dumps({{"grasps": grasps_to_json(grasps), "jax_modules": jax, "net": type(net).__name__}}))
"""
    run = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["jax_modules"] == [] and result["net"] == "GraspSqueezeNetTorch"
    by_jax = jax_detector.detect(depth=scene.depth, max_grasps=5)
    from jaxgrasp.grasp import Grasp

    _assert_same_grasps(by_jax, [Grasp(**{k: v for k, v in g.items() if k != "angle_deg"}) for g in result["grasps"]])


def test_an_export_runs_where_jax_cannot_be_imported(tiny, jax_detector, scene, tmp_path):
    """jaxgrasp.export_runtime and GraspDetector.from_export with jax, flax, optax, orbax and grain hidden."""
    from without_jax import run_without_jax

    ckpt, exported = tiny
    np.save(tmp_path / "depth.npy", scene.depth)
    run = run_without_jax(f"""
import json, numpy as np
from jaxgrasp.export_runtime import load_export
from jaxgrasp.detect import GraspDetector, grasps_to_json
model = load_export({str(exported.path)!r})
grasps = GraspDetector.from_export({str(exported.path)!r}, threshold=-float("inf")).detect(
    depth=np.load({str(tmp_path / 'depth.npy')!r}), max_grasps=5)
print(json.dumps({{"format": model.format, "grasps": grasps_to_json(grasps)}}))
""")
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout.splitlines()[-1])
    assert result["format"] == "torch"
    from jaxgrasp.grasp import Grasp

    _assert_same_grasps(jax_detector.detect(depth=scene.depth, max_grasps=5),
                        [Grasp(**{k: v for k, v in g.items() if k != "angle_deg"}) for g in result["grasps"]])


def _fake_maps(peak_rc=(20, 40), angle=0.3, width=0.2, size=64):
    """A predict function whose maps hold one quality blob at input pixel `peak_rc` (row, col)."""
    rows, cols = np.mgrid[:size, :size]
    quality = np.exp(-((rows - peak_rc[0]) ** 2 + (cols - peak_rc[1]) ** 2) / (2 * 3.0 ** 2))

    def predict(x):
        assert x.shape == (1, size, size, 1) and x.dtype == np.float32
        full = lambda v: np.broadcast_to(np.asarray(v, np.float32), (1, size, size, 1))  # noqa: E731
        return {"quality": full(quality[..., None]), "cos": full(math.cos(2 * angle)),
                "sin": full(math.sin(2 * angle)), "width": full(width)}

    return predict


@pytest.mark.parametrize("frame", [(480, 640), (720, 1280), (300, 300)])
def test_grasps_come_back_in_full_frame_pixels(frame):
    detector = GraspDetector(predict=_fake_maps(), spec=InputSpec(("depth",), 64, 200), source="injected maps")
    (g,) = detector.detect(depth=np.full(frame, 0.7, np.float32), max_grasps=3)
    h, w = frame
    cx, cy = (w - 200) // 2 + 99.5, (h - 200) // 2 + 99.5  # centre of the crop in the frame
    assert g.x == pytest.approx(cx + (40 - 31.5) * SCALE, abs=1e-6)
    assert g.y == pytest.approx(cy + (20 - 31.5) * SCALE, abs=1e-6)
    assert g.angle == pytest.approx(0.3, abs=1e-6)
    assert g.width == pytest.approx(0.2 * 150 * SCALE, rel=1e-6) and g.length == pytest.approx(g.width / 2)
    assert g.quality == pytest.approx(9 / 13, abs=1e-3)  # the blob (sigma 3) after GG-CNN's sigma-2 smoothing


def _object_detector(input_size=64, crop_size=200):
    """Quality = how far a pixel stands above the mean depth of the crop: the peak is the nearest object."""
    def predict(x):
        q = -x[..., :1] * 10
        zero = np.zeros_like(q)
        return {"quality": q, "cos": zero + 1, "sin": zero, "width": zero + 0.1}

    return GraspDetector(predict=predict, spec=InputSpec(("depth",), input_size, crop_size), source="depth peak")


def test_a_known_object_is_found_where_it_is_in_the_frame():
    depth = np.full((480, 640), 0.7, np.float32)
    cv2.circle(depth, (372, 201), 14, 0.62, -1)  # a 14-px disc 8 cm above the table, off the frame centre
    depth[::7, ::5] = np.nan  # sensor holes: in-painted as the readers do
    depth[300:305] = 0.0
    (g,) = _object_detector().detect(depth=depth, max_grasps=1)
    assert abs(g.x - 372) <= SCALE / 2 + 0.5 and abs(g.y - 201) <= SCALE / 2 + 0.5
    # millimetres as integers with depth_scale give the same grasp as metres
    (h,) = _object_detector().detect(depth=np.nan_to_num(depth * 1000).astype(np.uint16), depth_scale=0.001,
                                     max_grasps=1)
    assert (h.x, h.y) == (g.x, g.y)


@pytest.mark.parametrize("channels", [("rgb",), ("depth", "rgb")])
def test_rgb_and_rgbd_networks_detect_in_frame_pixels_and_refuse_wrong_channels(channels, tmp_path, scene):
    """A 3-channel (RGB) and a 4-channel (RGB-D) network from a checkpoint: the detector takes the channels
    its config names, returns each decoded peak mapped from input to frame pixels, and refuses a frame that
    lacks a channel or has the wrong number of colour channels."""
    network = {"name": "squeezenet", "options": {"in_channels": {("rgb",): 3, ("depth", "rgb"): 4}[channels]}}
    variables = jax.device_get(models.random_variables(models.build_network(network), 1))
    config = dict(CONFIG, use_depth="depth" in channels, use_rgb=True)
    save_variables(tmp_path / "net.ckpt", variables, network, config=config)
    detector = GraspDetector.from_checkpoint(tmp_path / "net.ckpt", **ALL_PEAKS)
    assert detector.spec.channels == channels and detector.spec.in_channels == network["options"]["in_channels"]

    depth, rgb = scene.depth[40:340, 10:610], scene.rgb[40:340, 10:610]  # a 600x300 frame: its crop is off-centre
    detection = detector.detect_frame(depth=depth if "depth" in channels else None, rgb=rgb, max_grasps=3)
    assert detection.frame.image.shape == (64, 64, network["options"]["in_channels"])
    assert detection.frame.frame_shape == (300, 600) and 1 <= len(detection.grasps) <= 3
    from jaxgrasp.decode import decode_maps

    in_input = decode_maps(detection.maps, max_grasps=3, min_distance=detector.peak_spacing, threshold=-math.inf)
    cx, cy = (600 - 200) // 2 + 99.5, (300 - 200) // 2 + 99.5  # the crop's centre in the frame
    want = sorted(((cx + (g.x - 31.5) * SCALE, cy + (g.y - 31.5) * SCALE) for g in in_input))
    got = sorted((g.x, g.y) for g in detection.grasps)
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert all(200 - 1 <= x <= 400 and 50 - 1 <= y <= 250 for x, y in got)

    missing = "depth" if "depth" in channels else "rgb"
    with pytest.raises(FrameError, match=f"trained on {' [+] '.join(channels)} but {missing} was not given"):
        detector.detect(depth=depth, rgb=None) if missing == "rgb" else detector.detect(rgb=rgb)
    with pytest.raises(FrameError, match=r"rgb must be \(H, W, 3\) uint8, got shape \(300, 600, 4\).*rgb\[:, :, :3\]"):
        detector.detect(depth=depth, rgb=np.concatenate([rgb, rgb[..., :1]], axis=2))
    with pytest.raises(FrameError, match="got a grey"):
        detector.detect(depth=depth, rgb=rgb[..., 0])
    # a checkpoint whose config names other channels than its network takes is refused, naming both
    save_variables(tmp_path / "depth-config.ckpt", variables, network, config=CONFIG)
    with pytest.raises(ExportError, match=f"takes {network['options']['in_channels']} input channel.*depth \\(1\\)"):
        GraspDetector.from_checkpoint(tmp_path / "depth-config.ckpt")


def test_peak_spacing_matches_evaluation():
    def frame_distance(spec):  # what the detector decodes with
        return GraspDetector(predict=None, spec=spec, source="spacing only").peak_spacing

    for size, crop in ((64, 200), (128, 300), (300, 300), (96, 250)):
        assert frame_distance(InputSpec(input_size=size, crop_size=crop)) == decode_distance(size, crop)


H, W = 480, 640
GOOD = np.full((H, W), 0.7, np.float32)
RGB = np.zeros((H, W, 3), np.uint8)


@pytest.mark.parametrize("kwargs, channels, match", [
    (dict(depth=np.zeros((H, W, 3), np.float32)), ("depth",), r"depth must be an \(H, W\) array in metres"),
    (dict(depth=np.full((H, W), 700, np.uint16)), ("depth",), r"integer dtype uint16.*depth_scale=0\.001"),
    (dict(depth=np.full((H, W), np.nan, np.float32)), ("depth",), "no valid pixel: all NaN"),
    (dict(depth=GOOD * 1000), ("depth",), r"median is 700\.0: this looks like millimetres.*depth_scale=0\.001"),
    (dict(depth=GOOD.astype(bool)), ("depth",), "float array in metres, got dtype bool"),
    (dict(depth=GOOD, rgb=RGB.astype(np.float32) / 255), ("depth", "rgb"), r"uint8 in 0\.\.255, got dtype float32"),
    (dict(depth=GOOD, rgb=np.zeros((H, W, 4), np.uint8)), ("depth", "rgb"), r"rgb\[:, :, :3\]"),
    (dict(rgb=np.zeros((H, W), np.uint8)), ("rgb",), "grey"),
    (dict(depth=GOOD, rgb=np.zeros((H, W - 1, 3), np.uint8)), ("depth", "rgb"), r"depth \(480, 640\) and rgb "
                                                                                r"\(480, 639\) differ in size"),
    (dict(rgb=RGB), ("depth",), "trained on depth but depth was not given"),
    (dict(depth=GOOD), ("depth", "rgb"), "trained on depth \\+ rgb but rgb was not given"),
    (dict(depth=GOOD[:150]), ("depth",), "frame 640x150 is smaller than the 200-px square crop"),
])
def test_frame_checks_raise_clear_errors(kwargs, channels, match):
    detector = GraspDetector(predict=None, spec=InputSpec(channels, 64, 200), source="checks only")
    with pytest.raises(FrameError, match=match):
        detector.detect(**kwargs)


def test_depth_files_of_each_kind_read(tmp_path):
    depth = np.random.default_rng(0).uniform(0.5, 0.8, (480, 640)).astype(np.float32)
    write_depth(tmp_path / "d.tiff", depth)
    np.save(tmp_path / "d.npy", depth)
    cv2.imwrite(str(tmp_path / "d.png"), (depth * 1000).astype(np.uint16))
    (tmp_path / "pcd0001.txt").write_text("FIELDS x y z rgb index\nDATA ascii\n0 0 700 0 641\n0 300 400 0 5\n")
    np.testing.assert_array_equal(read_depth_file(tmp_path / "d.tiff"), depth)
    np.testing.assert_array_equal(read_depth_file(tmp_path / "d.npy"), depth)
    assert read_depth_file(tmp_path / "d.png").dtype == np.uint16  # raw units: detect needs depth_scale
    pcd = read_depth_file(tmp_path / "pcd0001.txt")
    assert pcd.shape == (480, 640) and pcd[1, 1] == pytest.approx(0.7) and pcd[0, 5] == pytest.approx(0.5)
    (tmp_path / "d.exr").write_bytes(b"x")
    with pytest.raises(FrameError, match="unknown depth file type '.exr'"):
        read_depth_file(tmp_path / "d.exr")


def test_predict_on_a_real_cornell_sample(tiny, real_data, tmp_path, capsys):
    from train.predict import main

    sample = real_data / "cornell" / "01"
    ckpt, exported = tiny
    assert main(["--export", str(exported.path), "--depth", str(sample / "pcd0100d.tiff"), "--rgb",
                 str(sample / "pcd0100r.png"), "--out", str(tmp_path), "--max-grasps", "3"]) == 0
    out = capsys.readouterr().out
    record = json.loads((tmp_path / "pcd0100d.grasps.json").read_text())
    assert record["frame_shape"] == [480, 640] and record["input"]["crop_size"] == 200
    assert record["inputs"]["depth"].endswith("pcd0100d.tiff") and "(torch)" in record["source"]
    assert cv2.imread(str(tmp_path / "pcd0100d.grasps.png")).shape == (480, 640, 3)
    assert f"wrote {tmp_path / 'pcd0100d.grasps.json'}" in out
    assert all(0 <= g["x"] < 640 and 0 <= g["y"] < 480 for g in record["grasps"])
    # the grasps of the frame, not merely at most 3: the same as the checkpoint gives through JAX, and some
    from jaxgrasp.frames import read_depth_file as read

    by_jax = GraspDetector.from_checkpoint(ckpt).detect(depth=read(sample / "pcd0100d.tiff"), max_grasps=3)
    assert 1 <= len(record["grasps"]) == len(by_jax) <= 3
    for got, want in zip(record["grasps"], grasps_to_json(by_jax)):
        assert abs(got["x"] - want["x"]) <= 1.0 and abs(got["y"] - want["y"]) <= 1.0
    # each one a grasp of the frame: inside the 200-px centre crop, above the 0.2 decode floor, quality <= 1
    for g in record["grasps"]:
        assert 220 - 1 <= g["x"] <= 420 and 140 - 1 <= g["y"] <= 340 and g["width"] > 0
        assert 0.2 < g["quality"] <= 1.0 and math.isfinite(g["angle"])


def test_predict_without_arguments_runs_the_default_checkpoint_on_a_synthetic_scene(tiny_ckpt, tmp_path,
                                                                                  monkeypatch, capsys):
    from train.predict import main

    monkeypatch.chdir(tmp_path)
    assert main([]) == 2  # no checkpoints/cornell.ckpt here yet
    assert "python -m train.pretrain" in capsys.readouterr().err
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "cornell.ckpt").symlink_to(tiny_ckpt, target_is_directory=True)
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "no --depth/--rgb: generated synthetic scene 0" in out and "(JAX)" in out
    record = json.loads((tmp_path / "checkpoints" / "cornell.predict" / "synthetic-0.grasps.json").read_text())
    assert "synthetic" in record["inputs"]
    assert (tmp_path / "checkpoints" / "cornell.predict" / "synthetic-0.grasps.png").is_file()
    assert record["grasps"] == grasps_to_json(GraspDetector.from_checkpoint(tiny_ckpt).detect(
        depth=generate_sample(0, 0).depth, max_grasps=5))


def test_flip_average_runs_the_mirrored_frame_and_decodes_the_average():
    depth = np.full((480, 640), 0.7, np.float32)
    cv2.circle(depth, (372, 201), 14, 0.62, -1)
    plain = _object_detector()
    seen = []

    def predict(x):
        seen.append(x.copy())
        return plain.predict(x)

    flipped = GraspDetector(predict=predict, spec=plain.spec, source="depth peak", flip_average=True)
    (g,) = flipped.detect(depth=depth, max_grasps=1)
    assert len(seen) == 2 and np.array_equal(seen[1], seen[0][:, :, ::-1])
    # the fake network is mirror-equivariant (quality from depth, angle 0), so the average is its own maps
    assert (g.x, g.y, g.angle) == pytest.approx(tuple(getattr(plain.detect(depth=depth, max_grasps=1)[0], k)
                                                      for k in ("x", "y", "angle")))


def test_depth_files_refuse_what_they_cannot_read_by_name(tmp_path):
    """Upper-case and short suffixes read like the others; a missing file, a colour PNG and a pickled .npy are
    refused, naming the file."""
    depth = np.random.default_rng(1).uniform(0.5, 0.8, (48, 64)).astype(np.float32)
    write_depth(tmp_path / "d.TIF", depth)
    np.testing.assert_array_equal(read_depth_file(tmp_path / "d.TIF"), depth)
    (tmp_path / "pcd0002.pcd").write_text("FIELDS x y z rgb index\nDATA ascii\n0 0 700 0 641\n")
    assert read_depth_file(tmp_path / "pcd0002.pcd")[1, 1] == pytest.approx(0.7)
    with pytest.raises(FileNotFoundError) as info:
        read_depth_file(tmp_path / "none.tiff")
    assert str(info.value) == f"{tmp_path / 'none.tiff'}: depth file does not exist"
    cv2.imwrite(str(tmp_path / "colour.png"), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(FrameError) as info:
        read_depth_file(tmp_path / "colour.png")
    assert str(info.value) == f"{tmp_path / 'colour.png'}: expected a single-channel (16-bit) depth PNG"
    np.save(tmp_path / "objects.npy", np.array([{"depth": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ValueError, match="allow_pickle=False"):  # a .npy is data, never code to unpickle
        read_depth_file(tmp_path / "objects.npy")


def test_input_specs_round_trip_and_refuse_what_no_network_takes():
    spec = InputSpec(["depth", "rgb"], 96, 250, "label-centre")
    assert spec.channels == ("depth", "rgb") and spec.in_channels == 4 and InputSpec(("rgb",)).in_channels == 3
    assert spec.to_dict() == {"channels": ["depth", "rgb"], "input_size": 96, "crop_size": 250,
                              "crop": "label-centre", "normalisation": "ggcnn", "depth_units": "metres"}
    assert InputSpec.from_dict(spec.to_dict()) == spec
    with pytest.raises(ValueError) as info:
        InputSpec.from_dict({**spec.to_dict(), "mean": 0.5, "colour": "bgr"})
    assert str(info.value) == ("input spec has unknown field(s) ['colour', 'mean']; expected some of ['channels', "
                               "'crop', 'crop_size', 'depth_units', 'input_size', 'normalisation']")
    from jaxgrasp.frames import input_spec_from_config

    assert input_spec_from_config(None)[1] == "TrainConfig defaults (the checkpoint stores no config)"
    assert input_spec_from_config({})[1] == "TrainConfig defaults (the checkpoint stores no config)"


@pytest.mark.parametrize("rgb, message", [
    (np.zeros((48, 64, 4), np.uint8), "rgb must be (H, W, 3) uint8, got shape (48, 64, 4); drop the alpha channel "
                                      "with rgb[:, :, :3]"),
    (np.zeros((48, 64, 2), np.uint8), "rgb must be (H, W, 3) uint8, got shape (48, 64, 2)"),
    (np.zeros((48, 64, 3), np.float32), "rgb must be uint8 in 0..255, got dtype float32 (if it is in [0, 1]: "
                                        "(rgb * 255).round().astype(np.uint8))"),
    (np.zeros((48, 64, 3), np.uint16), "rgb must be uint8 in 0..255, got dtype uint16"),
])
def test_colour_checks_hint_only_where_the_hint_applies(rgb, message):
    from jaxgrasp.frames import check_rgb

    with pytest.raises(FrameError) as info:
        check_rgb(rgb)
    assert str(info.value) == message


def test_a_stored_config_gives_the_spec_it_trained_with():
    from jaxgrasp.frames import input_spec_from_config

    full = {"use_depth": False, "use_rgb": True, "input_size": 96, "crop_size": None, "crop": "label-centre"}
    spec, note = input_spec_from_config(full)
    assert spec == InputSpec(("rgb",), 96, 96, "label-centre") and note == "checkpoint config"  # None: no resize
    spec, note = input_spec_from_config(dict(full, crop_size=250), frame_scale=2.0)  # crops of 2x frames
    assert spec.crop_size == 500 and note == "checkpoint config"


@pytest.mark.parametrize("rotation, flip", [(35.0, False), (-120.0, True)])
def test_input_grasps_map_to_the_frame_rectangle_of_their_input_rectangle(rotation, flip):
    """`to_frame` through a crop that rotates and mirrors (as an augmented sample's does): the frame grasp's
    rectangle is the input rectangle's corners mapped back, and through an anisotropic map the opening and the
    jaw scale by their own axes."""
    from jaxgrasp.data.transforms import sample_matrix, warp_points
    from jaxgrasp.frames import to_frame
    from jaxgrasp.grasp import Grasp

    matrix = sample_matrix((300.5, 200.25), 200, 64, rotation_deg=rotation, flip_horizontal=flip)
    grasps = [Grasp(20.0, 41.0, 0.4, 12.0, 5.0, quality=0.8), Grasp(50.5, 9.0, -1.2, 7.0, 3.5)]
    for g, f in zip(grasps, to_frame(grasps, matrix)):
        want = warp_points(g.to_rectangle(), np.linalg.inv(matrix))
        np.testing.assert_allclose(sorted(map(tuple, f.to_rectangle())), sorted(map(tuple, want)), atol=1e-9)
        assert f.quality == g.quality
    (g,) = to_frame([Grasp(10.0, 20.0, 0.0, 8.0, 4.0)], np.diag([2.0, 0.5, 1.0]))
    assert (g.x, g.y, g.angle, g.width, g.length) == pytest.approx((5.0, 40.0, 0.0, 4.0, 8.0), abs=1e-12)
    # a matrix stored in float32 is inverted in float64 all the same
    m32 = matrix.astype(np.float32)
    assert to_frame(grasps, m32) == to_frame(grasps, m32.astype(np.float64))


def test_a_frame_as_small_as_the_crop_is_taken_and_untrained_channels_are_dropped():
    from jaxgrasp.frames import check_frame

    d, c = check_frame(InputSpec(("depth",), 64, 200), depth=np.full((200, 320), 0.7, np.float32))
    assert d.shape == (200, 320) and c is None
    d, c = check_frame(InputSpec(("rgb",), 64, 200), depth=GOOD, rgb=RGB)  # an RGB network: depth dropped
    assert d is None and c is RGB
    d, c = check_frame(InputSpec(("depth",), 64, 200), depth=GOOD, rgb=RGB)  # a depth network: colour dropped
    assert c is None and np.array_equal(d, GOOD)


def test_depth_checks_say_what_is_wrong_with_the_scale_and_keep_the_frame():
    from jaxgrasp.data.depth import inpaint_depth
    from jaxgrasp.frames import check_depth, prepare_frame

    for scale, message in ((0, "depth_scale (--depth-scale) is metres per depth unit and must be > 0, got 0"),
                           (-0.001, "depth_scale (--depth-scale) is metres per depth unit and must be > 0, got "
                                    "-0.001: the sign is wrong")):
        with pytest.raises(FrameError) as info:
            check_depth(GOOD, depth_scale=scale)
        assert str(info.value) == message
    assert check_depth(GOOD[:, :, None]).shape == (H, W)  # an (H, W, 1) image is a depth map
    holed = GOOD.copy()
    holed[100:140, 200:260] = np.nan
    prepared = prepare_frame(InputSpec(("depth",), 64, 200), depth=holed)
    assert prepared.frame_shape == (H, W) and prepared.image.shape == (64, 64, 1)
    np.testing.assert_array_equal(prepared.depth, inpaint_depth(holed))  # the full frame, holes filled
    assert np.isfinite(prepared.depth).all()


@pytest.mark.parametrize("fields, message", [
    (dict(channels=()), "input channels must be some of ('depth', 'rgb') (depth first), got ()"),
    (dict(channels=("ir",)), "input channels must be some of ('depth', 'rgb') (depth first), got ('ir',)"),
    (dict(channels=("depth", "depth")), "input channels must be some of ('depth', 'rgb') (depth first), got "
                                        "('depth', 'depth')"),
    (dict(channels=("rgb", "depth")), "input channels must be in the network's order ('depth', 'rgb'), got "
                                      "('rgb', 'depth')"),
    (dict(normalisation="imagenet"), "unknown normalisation 'imagenet'; this version knows 'ggcnn'"),
    (dict(input_size=7), "input_size must be at least 8 pixels, got 7"),
    (dict(crop_size=7), "crop_size must be at least 8 pixels, got 7"),
])
def test_an_input_spec_no_network_takes_is_refused_by_name(fields, message):
    with pytest.raises(ValueError) as info:
        InputSpec(**fields)
    assert str(info.value) == message
    assert InputSpec(input_size=8, crop_size=8).crop_size == 8  # the smallest allowed


@pytest.mark.parametrize("depth, message", [
    (np.zeros((48, 64, 3), np.float32), "depth must be an (H, W) array in metres, got shape (48, 64, 3)"),
    (np.full((48, 64), 700, np.uint16), "depth has integer dtype uint16: raw sensor units (millimetres on most depth "
                                        "cameras), not metres; pass depth_scale=0.001 (train.predict: --depth-scale "
                                        "0.001) to convert millimetres to metres"),
    (np.full((48, 64), np.nan, np.float32), "depth (48, 64) has no valid pixel: all NaN, zero or negative"),
    (np.full((48, 64), 700.0, np.float32), "depth median is 700.0: this looks like millimetres, the network expects "
                                           "metres; pass depth_scale=0.001 (train.predict: --depth-scale 0.001)"),
    (np.full((48, 64), True), "depth must be a float array in metres, got dtype bool"),
    (np.full((48, 64), "a"), "depth must be a float array in metres, got dtype <U1"),
])
def test_depth_that_is_not_metres_is_refused_saying_how_to_fix_it(depth, message):
    from jaxgrasp.frames import check_depth

    with pytest.raises(FrameError) as info:
        check_depth(depth)
    assert str(info.value) == message


def test_depth_in_metres_or_scaled_units_comes_back_as_float32_metres():
    from jaxgrasp.frames import check_depth

    far = check_depth(np.full((48, 64), 20.0))  # a 20 m median is still metres
    assert far.dtype == np.float32 and far[0, 0] == 20.0
    holed = np.full((48, 64), 650, np.uint16)
    holed[:24] = 0  # holes stay holes, and do not count towards the median
    metres = check_depth(holed, depth_scale=0.001)
    assert metres.dtype == np.float32 and metres[0, 0] == 0.0 and metres[40, 0] == pytest.approx(0.65, rel=1e-6)
