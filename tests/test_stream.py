"""Keeping up and never falling over (jaxgrasp.stream, the ROS 2 node's jaxgrasp.ros.worker; issue 30): the
newest frame wins and nothing queues, and each fault (a frame of zeros or NaNs, a depth image without camera
info, stamps out of order, a wrong encoding, a detector exception, a camera that stops) costs that frame with
one log line and a count while the loop goes on. Frames come from synthetic camera bags."""

import threading
import time

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags not installed (pip install 'jaxgrasp[ros]')")

from jaxgrasp.detect import GraspDetector  # noqa: E402
from jaxgrasp.frames import InputSpec  # noqa: E402
from jaxgrasp.robot import CameraIntrinsics  # noqa: E402
from jaxgrasp.ros import messages as m  # noqa: E402
from jaxgrasp.ros.bag import read_messages, write_camera_bag  # noqa: E402
from jaxgrasp.ros.pipeline import Topics  # noqa: E402
from jaxgrasp.ros.worker import FrameWorker  # noqa: E402
from jaxgrasp.stream import Closed, FrameGuard, LatestFrame  # noqa: E402

K = CameraIntrinsics(601.5, 598.25, 318.7, 243.1, 640, 480)
TOPICS = Topics()
START, PERIOD = 1_700_000_000_000_000_000, 33_333_333
F = m.RosbagsFactory()


def _scene(k: int = 0):
    """A table at 0.7 m with a box on it (depth in metres) and its colour image."""
    depth = np.full((480, 640), 0.7, np.float32)
    depth[200:260, 280 + 4 * k:360 + 4 * k] = 0.62
    return depth, np.full((480, 640, 3), 90, np.uint8)


def _detector(fail_on=(), delay=0.0):
    """Quality = height above the crop's mean depth, no network; raises on the calls numbered in fail_on."""
    calls = [0]

    def predict(x):
        calls[0] += 1
        if calls[0] in fail_on:
            raise RuntimeError(f"onnxruntime: [ShapeInferenceError] call {calls[0]}")  # what a runtime may raise
        time.sleep(delay)
        q = -x[..., :1] * 10
        zero = np.zeros_like(q)
        return {"quality": q, "cos": zero + 1, "sin": zero, "width": zero + 0.1}

    return GraspDetector(predict=predict, spec=InputSpec(("depth",), 64, 200), source="depth peak")


def _frame(k: int, depth=None, rgb=None, encoding="16UC1", info=True, stamp=None):
    d, c = _scene(k)
    t = START + k * PERIOD if stamp is None else stamp
    depth_msg = m.depth_to_image(F, d if depth is None else depth, t, "cam", encoding)
    info_msg = m.intrinsics_to_camera_info(F, K, t, "cam", 640, 480) if info else None
    return depth_msg, info_msg, m.rgb_to_image(F, c if rgb is None else rgb, t, "cam")


def _worker(detector=None, **kw):
    logs, published = [], []
    worker = FrameWorker(detector or _detector(), F, publish=published.append, log=logs.append, topics=TOPICS,
                         report_every=0, **kw)
    return worker, logs, published


def test_the_newest_frame_wins_and_drops_are_counted():
    slot = LatestFrame()
    assert slot.take(timeout=0.01) is None  # nothing came: the caller decides what a stall means
    assert slot.put(1) is False and slot.put(2) is True and slot.put(3) is True
    assert slot.take(0) == 3 and (slot.received, slot.dropped) == (3, 2)
    slot.put(4)
    slot.close()
    assert slot.take(0) == 4  # what was offered before the close is still handed out
    with pytest.raises(Closed):
        slot.take(0)


def test_each_fault_skips_its_frame_with_one_line_and_the_loop_goes_on():
    worker, logs, published = _worker(_detector(fail_on=(3,)))
    nan = np.full((480, 640), np.nan, np.float32)
    frames = [
        ("ok", _frame(0)),
        ("empty", _frame(1, depth=np.zeros((480, 640), np.float32))),  # a frame of zeros
        ("empty", _frame(2, depth=nan, encoding="32FC1")),  # of NaNs
        ("ok", _frame(3)),
        ("bad_message", _frame(4, info=False)),  # a depth image without its camera info
        ("out_of_order", _frame(5, stamp=START + 2 * PERIOD)),  # older than frame 3
        ("bad_message", (m.rgb_to_image(F, _scene(6)[1], START + 6 * PERIOD, "cam"), *_frame(6)[1:])),  # encoding
        ("detector_error", _frame(7)),  # the detector's 3rd call raises
        ("ok", _frame(8)),
    ]
    got = []
    for _, messages in frames:
        worker.offer(*messages)
        got.append(worker.step(timeout=1.0))
    assert got == ["frame" if kind == "ok" else "skipped" for kind, _ in frames]
    assert len(published) == 3 and [m.stamp_ns(p.poses) for p in published] == [START, START + 3 * PERIOD,
                                                                                  START + 8 * PERIOD]
    counts = worker.guard.counts
    assert dict(counts) == {"empty": 2, "bad_message": 2, "out_of_order": 1, "detector_error": 1}
    assert len(logs) == 5  # one line per fault; the same fault again within quiet_s (NaNs after zeros) is counted
    assert logs[0].startswith("skipped a frame (empty, 1 so far): /camera/camera/aligned_depth_to_color/image_raw: "
                              "sensor_msgs/msg/Image message stamped 1700000000.033 s in frame 'cam': the depth "
                              "image 640x480 is all zeros or NaNs")
    assert "no camera info" in logs[1] and "is not after the last processed frame's" in logs[2]
    assert "encoding 'rgb8' is not a depth encoding" in logs[3]
    assert logs[4] == ("skipped a frame (detector error, 1 so far): RuntimeError: onnxruntime: "
                       "[ShapeInferenceError] call 3")
    assert worker.summary() == ("3 processed, 0 dropped (newest wins), 6 skipped: 1 stamped out of order, 2 of zeros "
                                "or NaNs, 2 bad messages, 1 detector errors")


def test_frames_faster_than_detection_are_dropped_and_latency_stays_bounded():
    """100 frames at 200 Hz into a 20 ms detector: a queue would end 1.5 s behind; newest-wins stays within
    a few detections of the stamp and processes about one frame in four."""
    clock = time.monotonic_ns
    worker, _, published = _worker(_detector(delay=0.02), clock=clock)
    stop = threading.Event()
    loop = threading.Thread(target=worker.run, args=(stop,))
    loop.start()
    for k in range(100):
        messages = _frame(k % 3, stamp=clock())
        worker.offer(*messages)
        time.sleep(0.005)
    time.sleep(0.2)
    stop.set()
    loop.join(10)
    processed, dropped = worker.guard.processed, worker.slot.dropped
    assert processed + dropped == 100 and processed == len(published)
    assert 5 <= processed <= 60 and dropped >= 40
    assert max(worker.guard.latency_ns) < 0.5e9  # bounded: about one detection, never the backlog
    assert worker.guard.counts["out_of_order"] == 0


@pytest.mark.parametrize("policy, depth_alone, outcome", [("exit", False, "timeout"), ("exit", True, "timeout"),
                                                          ("wait", False, "stopped")])
def test_a_camera_that_stops_is_one_line_then_an_exit_or_a_wait(policy, depth_alone, outcome):
    worker, logs, _ = _worker(frame_timeout=0.3, on_timeout=policy)
    worker.offer(*_frame(0))
    stop = threading.Event()
    if depth_alone:  # depth images keep coming, their camera info does not: nothing syncs
        feeder = threading.Timer(0.15, worker.saw_depth)
        feeder.start()
    if policy == "wait":
        threading.Timer(1.0, stop.set).start()
    start = time.monotonic()
    assert worker.run(stop, poll=0.05) == outcome
    assert worker.guard.processed == 1 and worker.timeouts >= 1
    if policy == "exit":
        assert 0.3 <= time.monotonic() - start < 2.0 and len(logs) == 1
        what = ("depth images arrive on /camera/camera/aligned_depth_to_color/image_raw but no camera info / colour "
                "image on /camera/camera/aligned_depth_to_color/camera_info and /camera/camera/color/image_raw"
                if depth_alone else "nothing arrives on /camera/camera/aligned_depth_to_color/image_raw")
        assert what in logs[0] and logs[0].endswith("; stopping (on_timeout: exit)")
    else:
        assert 2 <= worker.timeouts <= 4 and all(line.endswith("waiting (on_timeout: wait)") for line in logs)


def test_a_bag_with_a_dead_frame_goes_through_the_node_step(tmp_path):
    """A synthetic camera bag (the driver's messages, serialised and read back) with a dropout of zeros in the
    middle: the node's step publishes the good frames and counts the bad one."""
    frames = [_scene(0), (np.zeros((480, 640), np.float32), np.zeros((480, 640, 3), np.uint8)), _scene(2)]
    bag = write_camera_bag(tmp_path / "camera", frames, K, start_ns=START, period_ns=PERIOD)
    by_stamp: dict = {}
    for topic, t, msg in read_messages(bag):
        role = {TOPICS.depth: 0, TOPICS.info: 1, TOPICS.rgb: 2}[topic]
        by_stamp.setdefault(t, [None] * 3)[role] = msg
    worker, logs, published = _worker()
    results = []
    for t in sorted(by_stamp):
        worker.offer(*by_stamp[t])
        results.append(worker.step(1.0))
    assert results == ["frame", "skipped", "frame"] and worker.guard.counts["empty"] == 1
    assert "all zeros or NaNs" in logs[0] and len(published) == 2


def test_the_guard_logs_a_repeated_fault_again_after_its_quiet_time():
    lines = []
    guard = FrameGuard(log=lines.append, quiet_s=0.0)
    for _ in range(3):
        assert guard.run(None, lambda: (_ for _ in ()).throw(ValueError("bad"))) is None
    assert guard.counts["bad_message"] == 3 and lines[-1] == "skipped a frame (bad message, 3 so far): bad"
