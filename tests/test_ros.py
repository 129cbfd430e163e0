"""jaxgrasp.ros and train.ros_bag: camera messages <-> arrays and intrinsics, grasps -> PoseStamped /
PoseArray / MarkerArray, a ROS 2 bag in and out (MCAP and sqlite3), clear errors for bad input, and the
rclpy node running the same per-frame step (under stand-ins for rclpy, message_filters and tf2_ros)."""

import json
import math
import re
import sys
import time
import types

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="rosbags not installed (pip install 'jaxgrasp[ros]')")
pytest.importorskip("torch")

from robot_fixtures import ALL_PEAKS, as_uint16_mm, camera_frames, tiny_export  # noqa: E402

from jaxgrasp.detect import GraspDetector  # noqa: E402
from jaxgrasp.frames import InputSpec  # noqa: E402
from jaxgrasp.robot import CameraIntrinsics, depth_at, pixel_grasp_in_base  # noqa: E402
from jaxgrasp.robot.transforms import make_transform, matrix_to_quaternion  # noqa: E402
from jaxgrasp.ros import messages as m  # noqa: E402
from jaxgrasp.ros.bag import open_writer, read_messages, write_camera_bag  # noqa: E402
from jaxgrasp.ros.pipeline import OUTPUT_TOPICS, GraspSettings, Topics, process_messages  # noqa: E402

K = CameraIntrinsics(601.5, 598.25, 318.7, 243.1, 640, 480)  # not the typical D435 values: read from the bag
TOPICS = Topics()
START, PERIOD = 1_700_000_000_000_000_000, 100_000_000
R_BASE_CAMERA = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # looking down at the table
T_BASE_CAMERA = make_transform(R_BASE_CAMERA, [0.45, -0.05, 0.82])
F = m.RosbagsFactory()


def _object_detector():
    """Quality = height above the crop's mean depth: the nearest object, with no network."""
    def predict(x):
        q = -x[..., :1] * 10
        zero = np.zeros_like(q)
        return {"quality": q, "cos": zero + 1, "sin": zero, "width": zero + 0.1}

    return GraspDetector(predict=predict, spec=InputSpec(("depth",), 64, 200), source="depth peak")


# ------------------------------------------------------------------------------------------ conversions


def test_depth_and_colour_images_convert_both_ways():
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.4, 0.9, (6, 5)).astype(np.float32)
    depth[1, 2] = np.nan
    d32, scale = m.image_to_depth(m.depth_to_image(F, depth, START, "cam", "32FC1"))
    np.testing.assert_array_equal(d32, depth)
    assert scale is None
    d16, scale = m.image_to_depth(m.depth_to_image(F, depth, START, "cam", "16UC1"))
    assert scale == 0.001 and d16.dtype == np.uint16 and d16[1, 2] == 0  # NaN -> the 16UC1 hole value
    np.testing.assert_array_equal(d16, as_uint16_mm(depth))
    rgb = rng.integers(0, 256, (6, 5, 3), dtype=np.uint8)
    for encoding in ("rgb8", "bgr8"):
        msg = m.rgb_to_image(F, rgb, START, "cam", encoding)
        np.testing.assert_array_equal(m.image_to_rgb(msg), rgb)
    bgr = m.rgb_to_image(F, rgb, START, "cam", "bgr8")
    np.testing.assert_array_equal(np.asarray(bgr.data).reshape(6, 5, 3), rgb[:, :, ::-1])
    # padded rows and big-endian data, as some drivers publish
    mm = as_uint16_mm(depth)
    rows = np.zeros((6, 5 * 2 + 6), np.uint8)
    rows[:, :10] = mm.astype(">u2").view(np.uint8)
    msg = F.new("sensor_msgs/msg/Image", header=m.header(F, START, "cam"), height=6, width=5, encoding="16UC1",
                is_bigendian=1, step=16, data=rows.reshape(-1))
    np.testing.assert_array_equal(m.image_to_depth(msg)[0], mm)
    assert m.stamp_ns(msg) == START and msg.header.frame_id == "cam"


def test_camera_info_gives_the_intrinsics_of_its_images():
    info = m.intrinsics_to_camera_info(F, K, START, "cam")
    assert m.camera_info_to_intrinsics(info) == K
    info.binning_x = info.binning_y = 2
    info.roi.x_offset, info.roi.y_offset, info.roi.width, info.roi.height = 100, 40, 400, 300
    got = m.camera_info_to_intrinsics(info)
    assert (got.fx, got.fy, got.cx, got.cy) == (K.fx / 2, K.fy / 2, (K.cx - 100) / 2, (K.cy - 40) / 2)
    assert m.camera_info_size(info) == (150, 200)
    zero = m.intrinsics_to_camera_info(F, K, START, "cam")
    zero.k = np.zeros(9)
    with pytest.raises(m.RosMessageError, match=r"/cam/info: sensor_msgs/msg/CameraInfo message stamped .* not a "
                                                r"calibrated camera matrix"):
        m.camera_info_to_intrinsics(zero, "/cam/info")


@pytest.mark.parametrize("encoding, convert, match", [
    ("rgb8", m.image_to_depth, r"/t: sensor_msgs/msg/Image message stamped 1700000000\.000 s in frame 'cam': encoding "
                               r"'rgb8' is not a depth encoding \(a colour image.*expected 32FC1 \(metres\) or 16UC1"),
    ("16UC1", m.image_to_rgb,
     r"/t: .*encoding '16UC1' is not a colour encoding \(a depth image.*expected rgb8 or bgr8"),
    ("32FC1", m.image_to_depth, r"/t: .*data holds 12 bytes, a 2x2 32FC1 image with step 8 needs 16"),
])
def test_bad_images_are_refused_naming_topic_and_message(encoding, convert, match):
    msg = F.new("sensor_msgs/msg/Image", header=m.header(F, START, "cam"), height=2, width=2, encoding=encoding,
                step=8 if encoding == "32FC1" else 6, data=np.zeros(12, np.uint8))
    with pytest.raises(m.RosMessageError, match=match):
        convert(msg, "/t")


def test_markers_outline_each_grasp_where_it_lies_in_the_image():
    """The finger pads of each gripper outline, projected back through K, lie the pixel grasp's opening
    width apart along its closing direction, centred on it; colours go from red to green with quality."""
    depth = np.full((480, 640), 0.7, np.float32)
    import cv2

    cv2.circle(depth, (372, 201), 14, 0.62, -1)
    cv2.circle(depth, (260, 300), 10, 0.66, -1)
    frame = m.depth_to_image(F, depth, START, "cam", "32FC1")
    out = process_messages(_object_detector(), F, frame, m.intrinsics_to_camera_info(F, K, START, "cam"),
                           topics=Topics(depth="/d", rgb=None), settings=GraspSettings(max_grasps=3))
    markers = out.markers.markers
    assert markers[0].action == m.MARKER_DELETEALL and len(markers) == 1 + 2 * len(out.located.poses) >= 3
    for k, (g, pose) in enumerate(zip(out.located.pixel_grasps, out.located.poses)):
        outline = markers[1 + 2 * k]
        assert outline.type == m.MARKER_LINE_LIST and outline.header.frame_id == "cam" and outline.id == k
        T = m.pose_to_matrix(outline.pose)
        pts = np.array([[p.x, p.y, p.z] for p in outline.points]) @ T[:3, :3].T + T[:3, 3]
        pads = K.project(pts[4:8]).reshape(2, 2, 2).mean(axis=1)  # midpoints of the two pads
        np.testing.assert_allclose(pads.mean(axis=0), [g.x, g.y], atol=1e-6)
        np.testing.assert_allclose(pads[1] - pads[0], g.width * np.array([math.cos(g.angle), -math.sin(g.angle)]),
                                   atol=1e-6)
        assert (outline.color.r, outline.color.g) == pytest.approx(m.quality_colour(pose.quality)[:2])
        assert markers[2 + 2 * k].text == f"{k + 1}: {pose.quality:.2f}"
    assert m.quality_colour(0.0) == (1.0, 0.0, 0.0) and m.quality_colour(1.0) == (0.0, 1.0, 0.0)


# ---------------------------------------------------------------------------------------------- bags


def _base_from_camera(tmp_path):
    path = tmp_path / "T_base_camera.json"
    path.write_text(json.dumps({"T_base_camera": {"position": T_BASE_CAMERA[:3, 3].tolist(),
                                                  "quaternion": matrix_to_quaternion(R_BASE_CAMERA).tolist()},
                                "base_frame": "table"}))
    return path


def _raw_frame(msgs, k):
    """The k-th depth (uint16 mm) and colour (RGB from bgr8) of a camera bag, decoded with plain numpy."""
    depth = [x for topic, _, x in msgs if topic == TOPICS.depth][k]
    colour = [x for topic, _, x in msgs if topic == TOPICS.rgb][k]
    assert depth.encoding == "16UC1" and colour.encoding == "bgr8"
    mm = np.frombuffer(np.asarray(depth.data).tobytes(), "<u2").reshape(depth.height, depth.width)
    rgb = np.asarray(colour.data).reshape(colour.height, colour.width, 3)[:, :, ::-1]
    return mm, rgb


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_of_camera_frames_gives_the_poses_of_pixel_grasp_in_base(storage, tmp_path, capsys):
    from train.ros_bag import main

    frames, source = camera_frames(2)
    camera = write_camera_bag(tmp_path / "camera", frames, K, depth_encoding="16UC1", rgb_encoding="bgr8",
                              rgb_offset_ns=5_000_000, start_ns=START, period_ns=PERIOD, storage=storage)
    out = tmp_path / "grasps"
    assert main(["--bag", str(camera), "--out", str(out), "--export", str(tiny_export()), "--threshold=-inf",
                 "--base-from-camera", str(_base_from_camera(tmp_path)), "--png", str(tmp_path / "png")]) == 0
    printed = capsys.readouterr().out
    total = re.search(r"ros_bag: 2 frames, (\d+) grasps \(0 frames without one\), [0-9.]+ frames/s \(messages in",
                      printed)
    assert total, printed
    assert f"wrote {out}: /grasp_detector/grasp, /grasp_detector/grasps, /grasp_detector/markers in frame 'table'" \
        in printed
    got = read_messages(out)
    assert {t for t, _, _ in got} == {TOPICS.depth, TOPICS.rgb, TOPICS.info, *OUTPUT_TOPICS.values()}
    assert list((out).glob("*.mcap" if storage == "mcap" else "*.db3"))
    by = {name: [(t, x) for topic, t, x in got if topic == OUTPUT_TOPICS[name]] for name in OUTPUT_TOPICS}
    assert [len(v) for v in by.values()] == [2, 2, 2]
    inputs = read_messages(camera)
    detector = GraspDetector.from_export(tiny_export(), **ALL_PEAKS)
    grasps = 0
    for k in range(2):
        stamp = START + k * PERIOD
        mm, rgb = _raw_frame(inputs, k)
        expected = []
        for g in detector.detect(depth=mm, rgb=rgb, depth_scale=0.001, max_grasps=5):
            expected.append(pixel_grasp_in_base(g, depth_at(mm * 0.001, g.x, g.y), K, T_BASE_CAMERA, np.eye(4)))
        (t_pose, pose), (t_poses, poses), (_, markers) = by["pose"][k], by["poses"][k], by["markers"][k]
        assert t_pose == t_poses == stamp + 5_000_000  # written when the last input (the colour image) arrived
        for msg in (pose, poses, markers.markers[0], markers.markers[-1]):
            assert m.stamp_ns(msg) == stamp and msg.header.frame_id == "table"
        assert len(poses.poses) == len(expected) >= 1
        grasps += len(expected)
        for p, e in zip([pose.pose] + list(poses.poses), expected[:1] + expected):
            np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], e.position, atol=1e-9)
            np.testing.assert_allclose([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
                                       e.quaternion, atol=1e-9)
        assert len(markers.markers) == 1 + 2 * len(expected)
        assert (tmp_path / "png" / f"frame_{k:04d}.markers.png").is_file()
    assert int(total.group(1)) == grasps, f"{source} frames"


def test_bag_without_a_base_transform_gives_poses_in_the_camera_frame(tmp_path):
    out = tmp_path / "out"
    camera = write_camera_bag(tmp_path / "camera", [(f[0], None) for f in camera_frames(1)[0]], K,
                              depth_encoding="32FC1", topics=Topics(rgb=None))
    from jaxgrasp.ros.bag import detect_in_bag

    detector = GraspDetector.from_export(tiny_export(), **ALL_PEAKS)
    summary = detect_in_bag(camera, out, detector, Topics(rgb="/not/recorded"), GraspSettings(max_grasps=1),
                            copy_inputs=False)
    assert (summary.frames, summary.grasps, summary.frame_id) == (1, 1, "camera_color_optical_frame")
    got = read_messages(out)
    assert {t for t, _, _ in got} == set(OUTPUT_TOPICS.values())  # --grasps-only
    (pose,) = [x for t, _, x in got if t == OUTPUT_TOPICS["pose"]]
    assert pose.header.frame_id == "camera_color_optical_frame"
    # the detector's best grasp on the recorded metres (32FC1: float32), deprojected with no transform at all
    depth = np.asarray(camera_frames(1)[0][0][0], np.float32).astype(np.float64)
    (g,) = detector.detect(depth=depth, max_grasps=1)
    want = pixel_grasp_in_base(g, depth_at(depth, g.x, g.y), K, np.eye(4), np.eye(4))
    p = pose.pose
    np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], want.position, atol=1e-9)
    np.testing.assert_allclose([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
                               want.quaternion, atol=1e-9)
    assert 0.3 < p.position.z < 2.5  # in front of the camera, at the scene's depth


def _bag(path, messages):
    """A bag of (topic, msgtype, message) written in order, bag time = header stamp."""
    ts = F.typestore
    with open_writer(path, "mcap") as writer:
        conns = {}
        for topic, msgtype, msg in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], m.stamp_ns(msg), ts.serialize_cdr(msg, msgtype))
    return path


IMG, INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
DEPTH = np.full((480, 640), 0.7, np.float32)
RGB = np.zeros((480, 640, 3), np.uint8)


def _depth(encoding="16UC1"):
    return (TOPICS.depth, IMG, m.depth_to_image(F, DEPTH, START, "cam", encoding))


def _info(width=640, height=480):
    return (TOPICS.info, INFO, m.intrinsics_to_camera_info(F, K, START, "cam", width, height))


def _rgb(shape=(480, 640, 3)):
    return (TOPICS.rgb, IMG, m.rgb_to_image(F, np.zeros(shape, np.uint8), START + 1000, "cam"))


@pytest.mark.parametrize("messages, flags, match", [
    ([_depth(), _info(), _rgb()], ["--depth-topic", TOPICS.rgb, "--info-topic", TOPICS.info, "--rgb-topic", ""],
     r"/camera/camera/color/image_raw: sensor_msgs/msg/Image message stamped 1700000000\.000 s in frame 'cam': "
     r"encoding 'rgb8' is not a depth encoding"),
    ([_depth(), _rgb()], [], r"missing camera info: the bag has no topic /camera/camera/aligned_depth_to_color/"
                             r"camera_info \(--info-topic\); its image and camera info topics: /camera/camera/"
                             r"aligned_depth_to_color/image_raw \(Image\), /camera/camera/color/image_raw \(Image\)"),
    ([_depth(), _info(1280, 720), _rgb()], [], r"frames of different sizes: /camera/camera/aligned_depth_to_color/"
                                               r"image_raw: .* is 640x480 but .*/camera_info: .* describes 1280x720"),
    ([_depth(), _info(), _rgb((480, 600, 3))], [], r"frames of different sizes: .* is 640x480 but /camera/camera/"
                                                   r"color/image_raw: .* is 600x480; the depth must be registered"),
    ([_depth(), _info()], ["--depth-topic", "/depth"], r"the bag has no topic /depth \(--depth-topic\)"),
    ([_depth(), _info()], ["--rgb-topic", TOPICS.depth], r"--depth-topic and --rgb-topic name one topic"),
    ([_depth(), _info(), _rgb()], ["--info-topic", TOPICS.rgb, "--rgb-topic", ""],
     r"/camera/camera/color/image_raw \(--info-topic\) carries sensor_msgs/msg/Image, "
     r"expected sensor_msgs/msg/CameraInfo"),
])
def test_bad_bags_get_errors_naming_topic_and_message(messages, flags, match, tmp_path, capsys):
    from train.ros_bag import main

    bag = _bag(tmp_path / "bad", messages)
    assert main(["--bag", str(bag), "--out", str(tmp_path / "out"), "--export", str(tiny_export())] + flags) == 2
    err = capsys.readouterr().err
    assert err.startswith("ros_bag: error: ")
    assert re.search(match, err), err
    assert not (tmp_path / "out").exists()  # no half-written output


def test_without_arguments_it_runs_on_a_demo_bag_and_says_so(tmp_path, monkeypatch, capsys):
    from train.ros_bag import main

    monkeypatch.chdir(tmp_path)
    assert main([]) == 2 and "checkpoints/cornell.ckpt: no such checkpoint directory" in capsys.readouterr().err
    assert main(["--export", str(tiny_export()), "--threshold=-inf", "--demo-frames", "1"]) == 0
    out = capsys.readouterr().out
    assert "no --bag: wrote the demo camera bag checkpoints/ros_demo/camera from 1 synthetic 640x480 scenes" in out
    assert re.search(r"ros_bag: 1 frames, [1-5] grasps \(0 frames without one\)", out), out
    assert "in frame 'camera_color_optical_frame'" in out
    assert (tmp_path / "checkpoints/ros_demo/png/frame_0000.markers.png").is_file()


# ---------------------------------------------------------------------------------------------- node


class _Module(types.ModuleType):
    """A stand-in message package: every attribute is a rosbags message class of that name."""

    def __getattr__(self, name):
        if name.startswith("__"):
            raise AttributeError(name)
        msgtype = f"{self.__name__.split('.')[0]}/msg/{name}"
        return lambda **fields: F.new(msgtype, **fields)


def _fake_ros(monkeypatch, T_base_camera):
    """rclpy, message_filters and tf2_ros stand-ins recording what the node does."""
    calls = {"published": {}, "lookups": [], "logs": []}

    class Node:
        def __init__(self, name, parameters=None):
            self._name, self._parameters = name, parameters or {}

        def declare_parameter(self, name, default):
            return types.SimpleNamespace(value=self._parameters.get(name, default))

        def get_name(self):
            return self._name

        def create_publisher(self, msg_type, topic, depth):
            publish = lambda msg: calls["published"].setdefault(topic, []).append(msg)  # noqa: E731
            return types.SimpleNamespace(publish=publish)

        def get_logger(self):
            log = lambda text, **kw: calls["logs"].append(text)  # noqa: E731
            return types.SimpleNamespace(info=log, warning=log, error=log)

        def destroy_node(self):
            calls["destroyed"] = True

    class Synchronizer:
        def __init__(self, subs, queue_size, slop):
            calls["subscribed"] = [s.topic for s in subs]

        def registerCallback(self, callback):
            calls["callback"] = callback

    class Buffer:
        def lookup_transform(self, target, source, time, timeout):
            calls["lookups"].append((target, source, time))
            q = matrix_to_quaternion(T_base_camera[:3, :3])
            t = T_base_camera[:3, 3]
            return types.SimpleNamespace(transform=types.SimpleNamespace(
                translation=types.SimpleNamespace(x=t[0], y=t[1], z=t[2]),
                rotation=types.SimpleNamespace(x=q[0], y=q[1], z=q[2], w=q[3])))

    rclpy = types.ModuleType("rclpy")
    rclpy.node = types.SimpleNamespace(Node=Node)
    rclpy.qos = types.SimpleNamespace(qos_profile_sensor_data="sensor data")
    rclpy.time = types.SimpleNamespace(Time=types.SimpleNamespace(from_msg=lambda stamp: m.stamp_ns(
        types.SimpleNamespace(header=types.SimpleNamespace(stamp=stamp)))))
    rclpy.duration = types.SimpleNamespace(Duration=lambda seconds: seconds)
    modules = {"rclpy": rclpy, "rclpy.node": rclpy.node, "rclpy.qos": rclpy.qos, "rclpy.time": rclpy.time,
               "rclpy.duration": rclpy.duration,
               "message_filters": types.SimpleNamespace(
                   Subscriber=lambda node, t, topic, qos_profile: types.SimpleNamespace(
                       topic=topic, registerCallback=lambda f: calls.setdefault("alone", {}).__setitem__(topic, f)),
                   ApproximateTimeSynchronizer=Synchronizer),
               "tf2_ros": types.SimpleNamespace(Buffer=Buffer, TransformListener=lambda buffer, node: None)}
    for package in ("sensor_msgs", "geometry_msgs", "std_msgs", "builtin_interfaces", "visualization_msgs"):
        modules[package] = types.ModuleType(package)
        modules[f"{package}.msg"] = _Module(f"{package}.msg")
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    return calls


def test_node_publishes_what_the_bag_path_writes(tmp_path, monkeypatch):
    """The node, under stand-ins for rclpy/message_filters/tf2_ros, turns the messages of a camera bag into
    the same PoseStamped, PoseArray and markers as train.ros_bag (one process_messages), with the
    base <- camera transform looked up in TF at the image's stamp."""
    from jaxgrasp.ros.bag import detect_in_bag
    from jaxgrasp.ros.node import make_node

    frames, _ = camera_frames(1)
    camera = write_camera_bag(tmp_path / "camera", frames, K, start_ns=START)
    detector = GraspDetector.from_export(tiny_export(), **ALL_PEAKS)
    settings = GraspSettings(max_grasps=3, base_frame="table")
    detect_in_bag(camera, tmp_path / "out", detector, TOPICS, settings, T_base_camera=T_BASE_CAMERA)
    written = {t: x for t, _, x in read_messages(tmp_path / "out") if t in OUTPUT_TOPICS.values()}

    calls = _fake_ros(monkeypatch, T_BASE_CAMERA)
    node = make_node(detector, parameters={"use_tf": True, "base_frame": "table", "max_grasps": 3})
    assert calls["subscribed"] == [TOPICS.depth, TOPICS.info, TOPICS.rgb]
    by_topic = {t: x for t, _, x in read_messages(camera)}
    calls["callback"](by_topic[TOPICS.depth], by_topic[TOPICS.info], by_topic[TOPICS.rgb])
    deadline = time.monotonic() + 30  # the node's worker thread detects and publishes (newest frame wins)
    while "~/markers" not in calls["published"] and time.monotonic() < deadline:
        time.sleep(0.01)
    node.destroy_node()
    assert calls["destroyed"] and not node.thread.is_alive()
    assert calls["lookups"] == [("table", "camera_color_optical_frame", START)]
    published = {f"/grasp_detector/{t[2:]}": v for t, v in calls["published"].items()}  # ~/grasp -> node's name
    assert set(published) == set(OUTPUT_TOPICS.values()) and node.worker.guard.processed == 1
    assert list(calls["alone"]) == [TOPICS.depth]  # every depth image is counted, synced or not
    (pose,), (poses,), (markers,) = (published[OUTPUT_TOPICS[k]] for k in ("pose", "poses", "markers"))
    assert pose.header.frame_id == written[OUTPUT_TOPICS["pose"]].header.frame_id == "table"
    same_poses = [pose.pose] + list(poses.poses)
    bag_poses = [written[OUTPUT_TOPICS["pose"]].pose] + list(written[OUTPUT_TOPICS["poses"]].poses)
    assert len(same_poses) == len(bag_poses) >= 2
    for a, b in zip(same_poses, bag_poses):  # T from TF went through a quaternion: equal to rounding
        np.testing.assert_allclose(m.pose_to_matrix(a), m.pose_to_matrix(b), atol=1e-12)
    bag_markers = written[OUTPUT_TOPICS["markers"]].markers
    assert [(x.ns, x.id, x.type, x.text, len(x.points)) for x in markers.markers] == [
        (x.ns, x.id, x.type, x.text, len(x.points)) for x in bag_markers]


def test_node_without_ros_says_how_to_run_it(monkeypatch, capsys):
    from jaxgrasp.ros.node import main

    monkeypatch.setitem(sys.modules, "rclpy", None)
    assert main([]) == 2
    assert "needs a ROS 2 installation (rclpy): source /opt/ros/<distro>/setup.bash" in capsys.readouterr().err


def test_the_launch_file_passes_every_node_parameter():
    """grasp_detector.launch.py (not importable without ROS 2) names the node's parameters, in its order."""
    import ast
    import pathlib

    from jaxgrasp.ros import node

    tree = ast.parse((pathlib.Path(node.__file__).parent / "launch" / "grasp_detector.launch.py").read_text())
    (names,) = [ast.literal_eval(n.value) for n in tree.body
                if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", None) == "PARAMETERS"]
    assert names == tuple(node.PARAMETERS)
