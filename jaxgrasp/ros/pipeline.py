"""Messages in, messages out: the per-frame step that `train.ros_bag` and the ROS 2 node both run.

    out = process_messages(detector, factory, depth_msg, info_msg, rgb_msg, topics=topics, settings=settings,
                           T_base_camera=T)   # T: 4x4 or None (poses in the camera's optical frame)
    out.pose (PoseStamped of the best grasp, or None), out.poses (PoseArray), out.markers (MarkerArray)

`frame_from_messages` converts and cross-checks the three messages (encodings, sizes, a calibrated K) into a
`jaxgrasp.camera_grasps.CameraFrame`; `jaxgrasp.camera_grasps.locate_grasps` detects and deprojects; the
output messages carry the depth image's stamp and the frame the poses are in (the base frame when
T_base_camera is given, else the depth image's frame_id). `draw_markers` projects a MarkerArray back into
the camera image, as RViz would show it from the camera (for a PNG of what was published).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.camera_grasps import CameraFrame, LocatedGrasps, locate_grasps
from jaxgrasp.ros.messages import (
    MARKER_LINE_LIST,
    MARKER_TEXT,
    RosMessageError,
    camera_info_size,
    camera_info_to_intrinsics,
    describe,
    grasp_to_pose_stamped,
    grasps_to_markers,
    grasps_to_pose_array,
    image_to_depth,
    image_to_rgb,
    pose_to_matrix,
    stamp_ns,
)

# realsense-ros 4.x (`ros2 launch realsense2_camera rs_launch.py align_depth.enable:=true`)
DEFAULT_DEPTH_TOPIC = "/camera/camera/aligned_depth_to_color/image_raw"
DEFAULT_RGB_TOPIC = "/camera/camera/color/image_raw"
NODE_NAME = "grasp_detector"
OUTPUT_TOPICS = {"pose": f"/{NODE_NAME}/grasp", "poses": f"/{NODE_NAME}/grasps", "markers": f"/{NODE_NAME}/markers"}
OUTPUT_TYPES = {"pose": "geometry_msgs/msg/PoseStamped", "poses": "geometry_msgs/msg/PoseArray",
                "markers": "visualization_msgs/msg/MarkerArray"}


def info_topic_of(image_topic: str) -> str:
    """The camera_info topic beside an image topic (``.../image_raw`` -> ``.../camera_info``)."""
    return image_topic.rsplit("/", 1)[0] + "/camera_info" if "/" in image_topic else "camera_info"


@dataclasses.dataclass(frozen=True)
class Topics:
    """The camera topics: depth (aligned to the colour image), colour (None: depth only) and the
    CameraInfo of the depth image (default: the one beside the depth topic)."""

    depth: str = DEFAULT_DEPTH_TOPIC
    rgb: str | None = DEFAULT_RGB_TOPIC
    info: str | None = None

    def __post_init__(self):
        if self.info is None:
            object.__setattr__(self, "info", info_topic_of(self.depth))


@dataclasses.dataclass(frozen=True)
class GraspSettings:
    """What the output holds: at most `max_grasps` grasps; with a T_base_camera the poses are in
    `base_frame`; marker geometry in metres."""

    max_grasps: int = 5
    base_frame: str = "base_link"
    marker_finger_m: float = 0.04
    marker_pad_m: float = 0.02
    marker_line_m: float = 0.004


@dataclasses.dataclass(frozen=True, eq=False)
class FrameOutput:
    """One frame's result: what was located (pixels, depths, poses) and the messages to publish."""

    located: LocatedGrasps
    frame: CameraFrame
    pose: object | None  # PoseStamped of the best grasp; None when no grasp was found
    poses: object  # PoseArray, best first (empty when none)
    markers: object  # MarkerArray (a DELETEALL first, so old grasps vanish)


def frame_from_messages(depth_msg, info_msg, rgb_msg=None, *, topics: Topics = Topics()) -> CameraFrame:
    """A checked `CameraFrame` of a depth Image, its CameraInfo and (optionally) the colour Image; errors
    name the topic and the message (encoding, a missing camera info, images of different sizes)."""
    if info_msg is None:
        raise RosMessageError(f"{describe(topics.depth, depth_msg)}: no camera info; the grasp poses need the "
                              f"intrinsics published on {topics.info}")
    depth, scale = image_to_depth(depth_msg, topics.depth)
    intrinsics = camera_info_to_intrinsics(info_msg, topics.info)
    if camera_info_size(info_msg) != depth.shape:
        h, w = camera_info_size(info_msg)
        raise RosMessageError(f"frames of different sizes: {describe(topics.depth, depth_msg)} is "
                              f"{depth.shape[1]}x{depth.shape[0]} but {describe(topics.info, info_msg)} describes "
                              f"{w}x{h} images (use the camera_info of the depth image, e.g. "
                              f"aligned_depth_to_color/camera_info)")
    rgb = None
    if rgb_msg is not None:
        rgb = image_to_rgb(rgb_msg, topics.rgb or "rgb")
        if rgb.shape[:2] != depth.shape:
            raise RosMessageError(f"frames of different sizes: {describe(topics.depth, depth_msg)} is "
                                  f"{depth.shape[1]}x{depth.shape[0]} but {describe(topics.rgb, rgb_msg)} is "
                                  f"{rgb.shape[1]}x{rgb.shape[0]}; the depth must be registered to the colour "
                                  f"image (realsense-ros: align_depth.enable:=true)")
    return CameraFrame(depth=depth, depth_scale=scale, rgb=rgb, intrinsics=intrinsics, stamp_ns=stamp_ns(depth_msg),
                       frame_id=str(depth_msg.header.frame_id))


def grasp_messages(factory, located: LocatedGrasps, stamp: int, settings: GraspSettings = GraspSettings()):
    """(PoseStamped of the best grasp or None, PoseArray, MarkerArray) of located grasps."""
    frame_id = located.frame_id
    best = grasp_to_pose_stamped(factory, located.poses[0], stamp, frame_id) if located.poses else None
    return (best, grasps_to_pose_array(factory, located.poses, stamp, frame_id),
            grasps_to_markers(factory, located.poses, stamp, frame_id, finger_m=settings.marker_finger_m,
                              pad_m=settings.marker_pad_m, line_m=settings.marker_line_m))


def process_messages(detector, factory, depth_msg, info_msg, rgb_msg=None, *, topics: Topics = Topics(),
                     settings: GraspSettings = GraspSettings(), T_base_camera=None) -> FrameOutput:
    """Convert, detect, deproject and build the output messages of one frame (see the module docstring)."""
    frame = frame_from_messages(depth_msg, info_msg, rgb_msg, topics=topics)
    located = locate_grasps(detector, frame, T_base_camera=T_base_camera,
                            base_frame=settings.base_frame if T_base_camera is not None else None,
                            max_grasps=settings.max_grasps)
    pose, poses, markers = grasp_messages(factory, located, frame.stamp_ns, settings)
    return FrameOutput(located=located, frame=frame, pose=pose, poses=poses, markers=markers)


# ------------------------------------------------------------------------------------------ drawing


def draw_markers(image: np.ndarray, markers, intrinsics, T_camera_frame=None) -> np.ndarray:
    """Copy of an (H, W, 3) uint8 RGB image with the LINE_LIST and TEXT markers of a MarkerArray projected
    through the camera (T_camera_frame: the markers' frame in the camera's optical frame; identity when the
    markers are in the camera frame). Points behind the camera are skipped."""
    import cv2

    out = np.ascontiguousarray(image, dtype=np.uint8).copy()
    T = np.eye(4) if T_camera_frame is None else np.asarray(T_camera_frame, dtype=np.float64)
    for m in markers.markers:
        if int(m.type) not in (MARKER_LINE_LIST, MARKER_TEXT) or int(m.action) != 0:
            continue
        colour = tuple(int(round(255 * float(np.clip(v, 0, 1)))) for v in (m.color.r, m.color.g, m.color.b))
        M = T @ pose_to_matrix(m.pose)
        if int(m.type) == MARKER_TEXT:
            p = M[:3, 3]
            if p[2] > 0:
                x, y = intrinsics.project(p)
                cv2.putText(out, str(m.text), (int(round(x)) + 12, int(round(y)) - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            colour, 1, cv2.LINE_AA)
            continue
        pts = np.array([[q.x, q.y, q.z] for q in m.points], dtype=np.float64).reshape(-1, 3)
        cam = pts @ M[:3, :3].T + M[:3, 3]
        for a, b in zip(cam[0::2], cam[1::2]):
            if a[2] <= 0 or b[2] <= 0:
                continue
            pa, pb = intrinsics.project(np.stack([a, b]))
            cv2.line(out, tuple(int(round(v)) for v in pa), tuple(int(round(v)) for v in pb), colour, 2,
                     cv2.LINE_AA)
    return out
