"""ROS 2 messages <-> the project's frames, intrinsics and grasps, with no ROS import.

Reading works on any object with the message's fields: the dataclasses of `rosbags` (bags) and the
message classes of rclpy (the node) alike. Writing goes through a *factory* whose `new(msgtype, **fields)`
builds a message of a ROS type name such as ``"geometry_msgs/msg/PoseStamped"``: `RosbagsFactory` (fills
every field not given with its zero value, as rclpy's constructors do) or `RclpyFactory`.

Images (REP 118 for depth)
* depth ``32FC1``: float metres, holes NaN or 0;  ``16UC1`` (and ``mono16``): millimetres, holes 0
  (what the RealSense and most ROS drivers publish); returned as the raw array plus its scale.
* colour ``rgb8`` / ``bgr8`` -> (H, W, 3) uint8 RGB (rgba8 / bgra8 drop the alpha channel).
Rows may be padded (``step`` > width x pixel size) and big-endian; both are handled.

CameraInfo -> `CameraIntrinsics` from K, corrected for binning and ROI as REP 104 defines them.

Grasps -> messages: a `RobotGrasp` is a `geometry_msgs/Pose` (position, orientation x/y/z/w; the grasp
frame's columns are closing, jaw and approach, see `jaxgrasp.robot.camera`); the best grasp a
`PoseStamped`, all grasps a `PoseArray` (best first), and a `visualization_msgs/MarkerArray` that RViz and
Foxglove draw: a DELETEALL, then per grasp a LINE_LIST gripper outline in the grasp frame (two fingers of
`finger_m` along the approach axis ending at the grasp point, the opening width apart, with pads of `pad_m`
along the jaw axis, a palm and a stem)
coloured from red (quality 0) to green (quality 1), and a text marker with its rank and quality.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any, Protocol

import numpy as np

from jaxgrasp.robot.camera import CameraIntrinsics

DEPTH_ENCODINGS = {"32FC1": (np.float32, None), "16UC1": (np.uint16, 0.001), "mono16": (np.uint16, 0.001)}
COLOUR_ENCODINGS = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True)}

MARKER_LINE_LIST, MARKER_TEXT, MARKER_ADD, MARKER_DELETEALL = 5, 9, 0, 3  # visualization_msgs/Marker


class RosMessageError(ValueError):
    """A message the detector cannot take; the text names the topic, the message and what was expected."""


# ------------------------------------------------------------------------------------------ factories


class MessageFactory(Protocol):
    def new(self, msgtype: str, **fields) -> Any: ...


class RosbagsFactory:
    """Messages as `rosbags` dataclasses of a typestore (default: ROS 2 Humble's types); fields not given
    take their zero value (0, '', False, empty sequences, zero arrays, nested messages of zeros)."""

    def __init__(self, typestore=None):
        if typestore is None:
            from rosbags.typesys import Stores, get_typestore

            typestore = get_typestore(Stores.ROS2_HUMBLE)
        self.typestore = typestore

    def new(self, msgtype: str, **fields):
        try:
            cls = self.typestore.types[msgtype]
            _, defs = self.typestore.fielddefs[msgtype]
        except KeyError:
            raise RosMessageError(f"message type {msgtype} is not in the typestore") from None
        values = {}
        for name, desc in defs:
            values[name] = fields.pop(name) if name in fields else self._zero(desc)
        if fields:
            raise TypeError(f"{msgtype} has no field(s) {sorted(fields)}")
        return cls(**values)

    def _zero(self, desc):
        from rosbags.interfaces import Nodetype

        kind, detail = desc
        if kind == Nodetype.BASE:
            return _base_zero(detail[0])
        if kind == Nodetype.NAME:
            return self.new(detail)
        sub, length = detail
        if kind == Nodetype.ARRAY:
            if sub[0] == Nodetype.BASE and sub[1][0] != "string":
                return np.zeros(length, _numpy_dtype(sub[1][0]))
            return [self._zero(sub) for _ in range(length)]
        if sub[0] == Nodetype.BASE and sub[1][0] != "string":  # SEQUENCE
            return np.zeros(0, _numpy_dtype(sub[1][0]))
        return []


def _numpy_dtype(base: str):
    return {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "octet": np.uint8}.get(base, base)


def _base_zero(base: str):
    if base == "string":
        return ""
    if base == "bool":
        return False
    return 0.0 if base.startswith("float") else 0


class RclpyFactory:
    """Messages as the classes of an installed ROS 2 (``geometry_msgs.msg.PoseStamped`` and so on)."""

    def new(self, msgtype: str, **fields):
        package, _, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{package}.msg"), name)(**fields)


# ------------------------------------------------------------------------------------------- headers


def stamp_ns(msg) -> int:
    """header.stamp of a message in nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def describe(topic: str, msg) -> str:
    """'TOPIC: TYPE message stamped S.sss s (frame F)' for error messages."""
    kind = getattr(msg, "__msgtype__", None) or type(msg).__name__
    try:
        when = f" stamped {stamp_ns(msg) / 1e9:.3f} s"
        frame = f" in frame {msg.header.frame_id!r}"
    except AttributeError:
        when = frame = ""
    return f"{topic}: {kind} message{when}{frame}"


def header(factory: MessageFactory, stamp: int, frame_id: str):
    """std_msgs/Header of a stamp in nanoseconds and a frame id."""
    stamp = int(stamp)
    time = factory.new("builtin_interfaces/msg/Time", sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000)
    return factory.new("std_msgs/msg/Header", stamp=time, frame_id=str(frame_id))


# -------------------------------------------------------------------------------------------- images


def _buffer(data) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return np.ascontiguousarray(data).view(np.uint8).reshape(-1)
    try:
        return np.frombuffer(memoryview(data).cast("B"), np.uint8)
    except TypeError:  # a plain list of ints
        return np.asarray(data, dtype=np.uint8)


def _pixels(msg, topic: str, dtype, channels: int) -> np.ndarray:
    """(H, W, channels) native-endian array of an Image's data, honouring step and is_bigendian."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    row = w * channels * item
    if h <= 0 or w <= 0:
        raise RosMessageError(f"{describe(topic, msg)}: empty image ({w}x{h})")
    if step < row:
        raise RosMessageError(f"{describe(topic, msg)}: step {step} is shorter than a row of {w} {msg.encoding} "
                              f"pixels ({row} bytes)")
    raw = _buffer(msg.data)
    if raw.size < step * (h - 1) + row:
        raise RosMessageError(f"{describe(topic, msg)}: data holds {raw.size} bytes, a {w}x{h} {msg.encoding} "
                              f"image with step {step} needs {step * h}")
    if raw.size < step * h:  # last row unpadded
        raw = np.concatenate([raw, np.zeros(step * h - raw.size, np.uint8)])
    rows = np.ascontiguousarray(raw[:step * h].reshape(h, step)[:, :row])
    typed = rows.view(np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<"))
    return typed.reshape(h, w, channels).astype(dtype, copy=False)


def image_to_depth(msg, topic: str = "depth") -> tuple[np.ndarray, float | None]:
    """(H, W) depth of a sensor_msgs/Image and its scale: (float32 metres, None) for 32FC1, (uint16
    millimetres, 0.001) for 16UC1 / mono16."""
    encoding = str(msg.encoding)
    if encoding not in DEPTH_ENCODINGS:
        hint = " (a colour image: check --depth-topic / --rgb-topic)" if encoding in COLOUR_ENCODINGS else ""
        raise RosMessageError(f"{describe(topic, msg)}: encoding {encoding!r} is not a depth encoding{hint}; "
                              f"expected 32FC1 (metres) or 16UC1 (millimetres)")
    dtype, scale = DEPTH_ENCODINGS[encoding]
    return _pixels(msg, topic, dtype, 1)[:, :, 0], scale


def image_to_rgb(msg, topic: str = "rgb") -> np.ndarray:
    """(H, W, 3) uint8 RGB of an rgb8 / bgr8 (or rgba8 / bgra8) sensor_msgs/Image."""
    encoding = str(msg.encoding)
    if encoding not in COLOUR_ENCODINGS:
        hint = " (a depth image: check --depth-topic / --rgb-topic)" if encoding in DEPTH_ENCODINGS else ""
        raise RosMessageError(f"{describe(topic, msg)}: encoding {encoding!r} is not a colour encoding{hint}; "
                              f"expected rgb8 or bgr8")
    channels, bgr = COLOUR_ENCODINGS[encoding]
    pixels = _pixels(msg, topic, np.uint8, channels)[:, :, :3]
    return np.ascontiguousarray(pixels[:, :, ::-1] if bgr else pixels)


def depth_to_image(factory: MessageFactory, depth, stamp: int, frame_id: str, encoding: str = "32FC1"):
    """sensor_msgs/Image of a depth array: 32FC1 from metres (float), 16UC1 from metres (rounded to mm;
    NaN and out-of-range become 0, the hole value) or from uint16 millimetres as they are."""
    d = np.asarray(depth)
    if encoding == "32FC1":
        pixels = d.astype("<f4")
    elif encoding == "16UC1":
        if d.dtype == np.uint16:
            pixels = d.astype("<u2")
        else:
            mm = np.round(np.nan_to_num(d.astype(np.float64), nan=0.0) * 1000.0)
            pixels = np.where((mm > 0) & (mm < 65536), mm, 0).astype("<u2")
    else:
        raise ValueError(f"depth_to_image: encoding must be 32FC1 or 16UC1, got {encoding!r}")
    h, w = pixels.shape
    return factory.new("sensor_msgs/msg/Image", header=header(factory, stamp, frame_id), height=h, width=w,
                       encoding=encoding, is_bigendian=0, step=w * pixels.itemsize,
                       data=np.ascontiguousarray(pixels).view(np.uint8).reshape(-1))


def rgb_to_image(factory: MessageFactory, rgb, stamp: int, frame_id: str, encoding: str = "rgb8"):
    """sensor_msgs/Image (rgb8 or bgr8) of an (H, W, 3) uint8 RGB array."""
    c = np.asarray(rgb, dtype=np.uint8)
    if encoding not in ("rgb8", "bgr8"):
        raise ValueError(f"rgb_to_image: encoding must be rgb8 or bgr8, got {encoding!r}")
    pixels = np.ascontiguousarray(c[:, :, ::-1] if encoding == "bgr8" else c)
    h, w, _ = pixels.shape
    return factory.new("sensor_msgs/msg/Image", header=header(factory, stamp, frame_id), height=h, width=w,
                       encoding=encoding, is_bigendian=0, step=w * 3, data=pixels.reshape(-1))


# -------------------------------------------------------------------------------------- camera info


def _field(msg, lower: str):
    """A CameraInfo field under its ROS 2 (k, d) or ROS 1 (K, D) name."""
    return getattr(msg, lower) if hasattr(msg, lower) else getattr(msg, lower.upper())


def camera_info_size(msg) -> tuple[int, int]:
    """(height, width) of the images a CameraInfo describes, after its binning and ROI."""
    bx, by = max(int(msg.binning_x), 1), max(int(msg.binning_y), 1)
    roi = msg.roi
    w = int(roi.width) if int(roi.width) else int(msg.width)
    h = int(roi.height) if int(roi.height) else int(msg.height)
    return h // by, w // bx


def camera_info_to_intrinsics(msg, topic: str = "camera_info") -> CameraIntrinsics:
    """`CameraIntrinsics` of the images a sensor_msgs/CameraInfo describes: K, scaled by binning and
    shifted by the ROI offset (REP 104). Non-zero distortion is reported once (the deprojection is
    pinhole: use rectified images, or the aligned-depth stream whose driver reports none)."""
    K = np.asarray(_field(msg, "k"), dtype=np.float64).reshape(-1)
    if K.size != 9 or not np.all(np.isfinite(K)) or K[0] <= 0 or K[4] <= 0:
        raise RosMessageError(f"{describe(topic, msg)}: K = {K.tolist()} is not a calibrated camera matrix "
                              f"(fx and fy must be positive; an uncalibrated driver publishes zeros)")
    D = np.asarray(_field(msg, "d"), dtype=np.float64).reshape(-1)
    if D.size and np.any(np.abs(D) > 1e-9):
        warnings.warn(f"{topic}: distortion {msg.distortion_model} {np.round(D, 5).tolist()} is ignored; grasps "
                      f"are deprojected with the pinhole K (rectify the images for exact positions)", stacklevel=2)
    bx, by = max(int(msg.binning_x), 1), max(int(msg.binning_y), 1)
    ox, oy = int(msg.roi.x_offset), int(msg.roi.y_offset)
    h, w = camera_info_size(msg)
    try:
        base = CameraIntrinsics.from_matrix(K)
    except ValueError as exc:
        raise RosMessageError(f"{describe(topic, msg)}: {exc}") from None
    return CameraIntrinsics(base.fx / bx, base.fy / by, (base.cx - ox) / bx, (base.cy - oy) / by, w, h)


def intrinsics_to_camera_info(factory: MessageFactory, K: CameraIntrinsics, stamp: int, frame_id: str,
                              width: int | None = None, height: int | None = None):
    """sensor_msgs/CameraInfo of pinhole intrinsics (plumb_bob, zero distortion, P = [K | 0])."""
    w, h = width or K.width, height or K.height
    if not w or not h:
        raise ValueError("intrinsics_to_camera_info: the image size is needed (width/height)")
    P = np.zeros((3, 4))
    P[:, :3] = K.matrix
    return factory.new("sensor_msgs/msg/CameraInfo", header=header(factory, stamp, frame_id), height=int(h),
                       width=int(w), distortion_model="plumb_bob", d=np.zeros(5), k=K.matrix.reshape(-1),
                       r=np.eye(3).reshape(-1), p=P.reshape(-1))


# -------------------------------------------------------------------------------------------- grasps


def _point(factory, p):
    return factory.new("geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2]))


def grasp_to_pose(factory: MessageFactory, grasp):
    """geometry_msgs/Pose of a `RobotGrasp` (position in metres, orientation x, y, z, w)."""
    q = grasp.quaternion
    return factory.new("geometry_msgs/msg/Pose", position=_point(factory, grasp.position),
                       orientation=factory.new("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]),
                                               z=float(q[2]), w=float(q[3])))


def grasp_to_pose_stamped(factory: MessageFactory, grasp, stamp: int, frame_id: str):
    """geometry_msgs/PoseStamped of a `RobotGrasp` in `frame_id` at `stamp` (ns)."""
    return factory.new("geometry_msgs/msg/PoseStamped", header=header(factory, stamp, frame_id),
                       pose=grasp_to_pose(factory, grasp))


def grasps_to_pose_array(factory: MessageFactory, grasps, stamp: int, frame_id: str):
    """geometry_msgs/PoseArray of `RobotGrasp`s, best first."""
    return factory.new("geometry_msgs/msg/PoseArray", header=header(factory, stamp, frame_id),
                       poses=[grasp_to_pose(factory, g) for g in grasps])


def quality_colour(quality: float | None) -> tuple[float, float, float]:
    """RGB in [0, 1] from red (quality 0) through yellow to green (quality 1); grey when unknown."""
    if quality is None or not np.isfinite(quality):
        return (0.6, 0.6, 0.6)
    q = float(np.clip(quality, 0.0, 1.0))
    return (min(1.0, 2.0 * (1.0 - q)), min(1.0, 2.0 * q), 0.0)


def gripper_outline(width: float, finger_m: float, pad_m: float) -> np.ndarray:
    """(12, 3) LINE_LIST points of a parallel-jaw gripper in the grasp frame (x closing, y jaw, z approach,
    the grasp point at the origin): two fingers ending at the grasp point with pads of pad_m along the jaw
    axis (what a camera looking along the approach sees), the palm, the stem."""
    a, f, p = float(width) / 2.0, float(finger_m), float(pad_m) / 2.0
    return np.array([[-a, 0, -f], [-a, 0, 0], [a, 0, -f], [a, 0, 0],  # fingers
                     [-a, -p, 0], [-a, p, 0], [a, -p, 0], [a, p, 0],  # finger pads
                     [-a, 0, -f], [a, 0, -f],  # palm
                     [0, 0, -f], [0, 0, -2 * f]], dtype=np.float64)  # stem


def grasps_to_markers(factory: MessageFactory, grasps, stamp: int, frame_id: str, *, ns: str = "grasps",
                      finger_m: float = 0.04, pad_m: float = 0.02, line_m: float = 0.004, text_m: float = 0.015):
    """visualization_msgs/MarkerArray: DELETEALL, then per grasp (rank k from 0) a LINE_LIST gripper outline
    (id k in `ns`) and a text 'k+1: quality' above its stem (id k in `ns`/quality)."""
    head = header(factory, stamp, frame_id)
    zero = factory.new("builtin_interfaces/msg/Duration", sec=0, nanosec=0)
    markers = [factory.new("visualization_msgs/msg/Marker", header=head, ns="", id=0, action=MARKER_DELETEALL,
                           lifetime=zero)]
    for k, g in enumerate(grasps):
        r, gr, b = quality_colour(g.quality)
        colour = factory.new("std_msgs/msg/ColorRGBA", r=r, g=gr, b=b, a=1.0)
        pose = grasp_to_pose(factory, g)
        markers.append(factory.new(
            "visualization_msgs/msg/Marker", header=head, ns=ns, id=k, type=MARKER_LINE_LIST, action=MARKER_ADD,
            pose=pose, scale=factory.new("geometry_msgs/msg/Vector3", x=float(line_m), y=0.0, z=0.0),
            color=colour, lifetime=zero,
            points=[_point(factory, p) for p in gripper_outline(g.width, finger_m, pad_m)]))
        tip = g.position - 2.2 * finger_m * g.approach
        text_pose = factory.new("geometry_msgs/msg/Pose", position=_point(factory, tip),
                                orientation=factory.new("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=0.0, w=1.0))
        quality = "?" if g.quality is None else f"{g.quality:.2f}"
        markers.append(factory.new(
            "visualization_msgs/msg/Marker", header=head, ns=f"{ns}/quality", id=k, type=MARKER_TEXT,
            action=MARKER_ADD, pose=text_pose, scale=factory.new("geometry_msgs/msg/Vector3", x=0.0, y=0.0,
                                                                  z=float(text_m)),
            color=colour, lifetime=zero, text=f"{k + 1}: {quality}"))
    return factory.new("visualization_msgs/msg/MarkerArray", markers=markers)


# ----------------------------------------------------------------------------- reading grasps back


def pose_to_matrix(pose) -> np.ndarray:
    """4x4 T of a geometry_msgs/Pose."""
    from jaxgrasp.robot.transforms import make_transform, quaternion_to_matrix

    o, p = pose.orientation, pose.position
    return make_transform(quaternion_to_matrix([o.x, o.y, o.z, o.w], "pose.orientation"), [p.x, p.y, p.z])


def transform_to_matrix(transform) -> np.ndarray:
    """4x4 T of a geometry_msgs/Transform (translation, rotation), as TF2 returns it."""
    from jaxgrasp.robot.transforms import make_transform, quaternion_to_matrix

    r, t = transform.rotation, transform.translation
    return make_transform(quaternion_to_matrix([r.x, r.y, r.z, r.w], "transform.rotation"), [t.x, t.y, t.z])
