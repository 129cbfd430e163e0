"""jaxgrasp.realsense and train.live without a camera: frames injected into librealsense's software device
and read back through its syncer and align, as a camera's are: the intrinsics and the depth scale come from
the stream, and the grasps are those of the detector run directly on the same frames."""

import json
import signal
import sys
import time

import numpy as np
import pytest
from needs import absent
from robot_fixtures import ALL_PEAKS, camera_frames, tiny_export

try:
    import pyrealsense2  # noqa: F401
    RS_ERROR = None
except ImportError as exc:  # e.g. "libusb-1.0.so.0: cannot open shared object file" without libusb-1.0
    RS_ERROR = f"pyrealsense2 does not import here: {type(exc).__name__}: {exc}"


@pytest.fixture()
def realsense():
    """Skips without a pyrealsense2 that imports (libusb-1.0 missing, say); under CI=true that fails."""
    if RS_ERROR is not None:
        absent(RS_ERROR)


needs_rs = pytest.mark.usefixtures("realsense")
pytest.importorskip("torch")

from jaxgrasp.camera_grasps import grasp_depth  # noqa: E402
from jaxgrasp.detect import GraspDetector  # noqa: E402
from jaxgrasp.robot import CameraIntrinsics, pixel_grasp_in_base  # noqa: E402

K = CameraIntrinsics(612.3, 611.9, 321.4, 238.6)  # not the typical D435 values
SCALE = 0.00025  # an L515 / D405 depth unit, not the D435's 0.001


@needs_rs
def test_software_device_frames_carry_their_intrinsics_and_scale_and_give_the_detectors_grasps(tmp_path):
    from jaxgrasp.realsense import SoftwareCamera
    from train.live import LiveConfig, run

    frames, source = camera_frames(2)
    detector = GraspDetector.from_export(tiny_export(), **ALL_PEAKS)
    camera = SoftwareCamera(frames, K, depth_scale=SCALE).start()
    seen = []
    read = camera.read
    camera.read = lambda: seen.append(read()) or seen[-1]  # what the loop got from librealsense
    result = run(LiveConfig(camera="software", frames=3), detector, camera, show=False, out=tmp_path,
                 log=lambda s: None)
    assert result["frames"] == 3 and result["stopped"] == "frame limit" and camera.device is None  # stopped
    records = [json.loads(line) for line in (tmp_path / "grasps.jsonl").read_text().splitlines()]
    assert len(records) == 3 and len(list(tmp_path.glob("frame_*.png"))) == 3
    read_at = {f.stamp_ns: k for k, f in enumerate(seen)}  # the loop takes the newest frame: some may be dropped
    assert 3 + result["dropped"] <= len(seen) <= 3 + result["dropped"] + 2  # + one left in the slot, one in flight
    for record in records:
        k = read_at[record["stamp_ns"]]
        frame, (depth_m, rgb) = seen[k], frames[k % 2]
        i = frame.intrinsics
        assert (i.width, i.height) == (640, 480)
        np.testing.assert_allclose([i.fx, i.fy, i.cx, i.cy], [K.fx, K.fy, K.cx, K.cy], rtol=1e-6)  # float32 in rs
        assert frame.depth_scale == pytest.approx(SCALE, rel=1e-6) and record["depth_scale"] == frame.depth_scale
        assert frame.depth.dtype == np.uint16 and frame.depth.shape == (480, 640)
        np.testing.assert_array_equal(frame.rgb, rgb)
        injected = np.round(np.nan_to_num(depth_m) / SCALE).astype(np.uint16)
        assert np.mean(frame.depth == injected) > 0.8  # aligned to colour: identity extrinsics, edges resampled
        assert np.median(np.abs(frame.depth.astype(int) - injected)) == 0
        direct = detector.detect(depth=frame.depth, rgb=frame.rgb, depth_scale=frame.depth_scale, max_grasps=5)
        got = record["grasps"]
        assert len(got) == len(direct) >= 1
        for g, r in zip(direct, got):
            assert (r["x"], r["y"], r["angle"], r["width"], r["quality"]) == (g.x, g.y, g.angle, g.width, g.quality)
            pose = pixel_grasp_in_base(g, r["depth_m"], frame.intrinsics, np.eye(4), np.eye(4))
            np.testing.assert_allclose(r["position"], pose.position, atol=1e-12)
            assert r["depth_m"] == grasp_depth(frame.depth * frame.depth_scale, g)  # the stream's own units
            assert 0.3 < r["depth_m"] < 2.5
    assert source in ("real", "synthetic")


@needs_rs
def test_live_command_on_the_software_camera_prints_what_the_stream_reports(tmp_path, capsys):
    from train.live import main

    assert main(["--camera", "software", "--export", str(tiny_export()), "--threshold=-inf", "--frames", "2",
                 "--out", str(tmp_path), "--software-depth-scale", "0.0005"]) == 0
    out = capsys.readouterr().out
    assert "on librealsense software device jaxgrasp-software streaming 3 synthetic scenes" in out
    assert "live: stream 640x480, intrinsics fx=612.30 fy=611.90 cx=319.50 cy=239.50, depth scale 0.0005 m" in out
    assert "live: stopped (frame limit) after 2 frames" in out and "frames/s" in out
    assert len((tmp_path / "grasps.jsonl").read_text().splitlines()) == 2


@needs_rs
def test_ctrl_c_stops_the_loop_cleanly(tmp_path):
    """A SIGINT while frames stream (Python's default handler: KeyboardInterrupt, as Ctrl-C in a terminal)
    ends the loop with the camera stopped and the output closed."""
    from jaxgrasp.realsense import SoftwareCamera
    from train.live import LiveConfig, run

    camera = SoftwareCamera(camera_frames(1)[0], K, depth_scale=SCALE).start()
    read = camera.read

    def read_then_interrupt():
        frame = read()
        if camera.index == 3:
            signal.raise_signal(signal.SIGINT)
        return frame

    camera.read = read_then_interrupt
    detector = GraspDetector.from_export(tiny_export(), **ALL_PEAKS)
    # a terminal's handler, whatever an earlier test of this worker process left installed
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        result = run(LiveConfig(camera="software", frames=0), detector, camera, show=False, out=tmp_path,
                     log=lambda s: None)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert result["stopped"] == "Ctrl-C" and result["frames"] <= 3 and camera.device is None
    # the loop detects on the newest frame (the reader thread may be ahead): every frame it finished is written
    assert len((tmp_path / "grasps.jsonl").read_text().splitlines()) == result["frames"]


@needs_rs
def test_no_camera_is_a_clear_error(capsys):
    from train.live import main

    assert main(["--camera", "realsense", "--export", str(tiny_export())]) == 2
    assert "live: error: no RealSense camera found" in capsys.readouterr().err


def test_without_pyrealsense2_the_error_says_how_to_install_it(monkeypatch, capsys):
    from train.live import main

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    assert main(["--camera", "software", "--export", str(tiny_export())]) == 2
    err = capsys.readouterr().err
    assert "live: error: RealSense cameras need pyrealsense2" in err and "pip install 'jaxgrasp[realsense]'" in err


def _prewarmed(detector, frames):
    detector.detect(depth=frames[0][0], rgb=frames[0][1])  # the first call's start-up is not a frame's time
    return detector


@needs_rs
def test_bad_frames_and_a_detector_fault_skip_one_frame_each_and_the_loop_goes_on(tmp_path):
    """Through the software device: a dropout frame of zeros and a detector exception each cost that frame,
    with one line and a count; the run still ends on its frame limit."""
    import dataclasses

    from jaxgrasp.realsense import SoftwareCamera
    from train.live import LiveConfig, run

    good = camera_frames(1)[0][0]
    frames = [good, (np.zeros_like(good[0]), np.zeros_like(good[1]))]
    detector = _prewarmed(GraspDetector.from_export(tiny_export(), **ALL_PEAKS), frames)
    calls = [0]

    def predict(x):
        calls[0] += 1
        if calls[0] == 2:
            raise RuntimeError("onnxruntime: bad allocation")
        return detector.predict(x)

    camera = SoftwareCamera(frames, K, depth_scale=SCALE, fps=10).start()
    lines = []
    result = run(LiveConfig(camera="software", frames=3), dataclasses.replace(detector, predict=predict), camera,
                 show=False, out=tmp_path, log=lines.append)
    assert result["stopped"] == "frame limit" and result["frames"] == 3 and camera.device is None
    assert result["skipped"]["detector_error"] == 1 and result["skipped"]["empty"] >= 1
    empty = [line for line in lines if line.startswith("live: skipped a frame (empty, 1 so far): frame stamped")]
    assert len(empty) == 1 and "depth image 640x480 is all zeros or NaNs" in empty[0]
    assert "live: skipped a frame (detector error, 1 so far): RuntimeError: onnxruntime: bad allocation" in lines
    assert len((tmp_path / "grasps.jsonl").read_text().splitlines()) == 3


@needs_rs
@pytest.mark.parametrize("policy", ["exit", "wait"])
def test_a_camera_that_stops_sending_is_a_timeout_then_an_exit_or_a_wait(tmp_path, policy):
    """librealsense raises "Frame didn't arrive within ..." when a camera stalls: one line for the failed
    reads, one for the timeout, then the run ends (exit) or waits until frames come again (wait; here they
    come again once it has said so)."""
    import dataclasses
    import threading

    from jaxgrasp.realsense import SoftwareCamera
    from train.live import LiveConfig, run

    frames = camera_frames(1)[0]
    detector = _prewarmed(GraspDetector.from_export(tiny_export(), **ALL_PEAKS), frames)
    camera = SoftwareCamera(frames, K, depth_scale=SCALE, fps=20).start()
    read, forward, calls, second, raised = camera.read, detector.predict, [0], threading.Event(), [0]

    def predict(x):  # the camera stalls once the loop is on its second frame, for 2 s
        calls[0] += 1
        if calls[0] == 2:
            second.set()
        return forward(x)

    def stalling_read():  # until the loop has said it waits (on_timeout=exit: for good)
        if second.is_set() and not waited.is_set():
            time.sleep(0.1)
            raised[0] += 1
            raise RuntimeError("Frame didn't arrive within 100")
        return read()

    waited = threading.Event()
    detector = dataclasses.replace(detector, predict=predict)
    camera.read = stalling_read
    lines = []

    def log(line):
        lines.append(line)
        if line.endswith("waiting (--on-timeout wait)"):
            waited.set()

    done = []  # the loop in a thread of its own: a loop that never ends fails here instead of hanging the suite
    loop = threading.Thread(target=lambda: done.append(run(
        LiveConfig(camera="software", frames=6, frame_timeout=0.5, on_timeout=policy), detector, camera,
        show=False, out=tmp_path, log=log)), daemon=True)
    loop.start()
    loop.join(120)
    assert done, f"the loop did not end within 120 s: {lines}"
    result = done[0]
    # every failed read counted (how many fit in the stall depends on the machine's load: at least one)
    assert camera.device is None and result["read_errors"] == raised[0] >= 1, lines
    assert [line for line in lines if "camera read failed" in line] == [
        "live: camera read failed (1 so far), retrying: RuntimeError: Frame didn't arrive within 100"]
    silent = [line for line in lines if line.startswith("live: no frame from librealsense software device")]
    if policy == "exit":
        # 3 or 4: the frame waiting in the slot and a read already under way when the stall began
        assert result["stopped"] == "camera silent" and result["frames"] in (2, 3, 4)
        assert len(silent) == 1 and silent[0].endswith("; stopping (--on-timeout exit)")
    else:
        assert result["stopped"] == "frame limit" and result["frames"] == 6
        assert silent and all(line.endswith("; waiting (--on-timeout wait)") for line in silent), lines
