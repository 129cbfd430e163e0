"""One camera frame with its intrinsics in, grasps located in 3D out: the step that every robot-side
source shares (a ROS 2 bag, the ROS 2 node, a live RealSense camera).

    frame = CameraFrame(depth=depth_u16, depth_scale=0.001, rgb=rgb, intrinsics=K, stamp_ns=t, frame_id="cam")
    located = locate_grasps(detector, frame, T_base_camera=T, max_grasps=5)
    located.poses[0].position, located.pixel_grasps[0], located.detection   # best first

`locate_grasps` runs `GraspDetector.detect_frame` on the frame (depth as the sensor gave it, with its depth
scale) and carries each grasp to the base frame with `jaxgrasp.robot.pixel_grasp_in_base`, at the median
of the valid measured depths around its centre (`depth_at`; a grasp whose neighbourhood holds no valid
depth at all is dropped and counted). Without T_base_camera the poses are in the camera's optical frame.

numpy, scipy and OpenCV only: no JAX, no torch, no ROS, no librealsense.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.grasp import Grasp
from jaxgrasp.robot.camera import CameraIntrinsics, depth_at
from jaxgrasp.robot.chain import RobotGrasp, pixel_grasp_in_base
from jaxgrasp.robot.transforms import as_transform

DEPTH_WINDOW_PX = 2  # depth_at's window radius for a grasp centre (a 5x5 median)
WIDE_DEPTH_WINDOW_PX = 8  # the fallback when the 5x5 window is all holes (object edges, dark surfaces)


@dataclasses.dataclass(frozen=True, eq=False)
class CameraFrame:
    """One registered camera frame: depth as the sensor gives it (uint16 units times `depth_scale` metres,
    or float metres with depth_scale None; holes 0 or NaN), RGB (H, W, 3) uint8 or None, the pinhole
    intrinsics of these pixels, the capture time (ns since the epoch or the device's clock) and the name of
    the camera's optical frame (ROS frame_id)."""

    depth: np.ndarray | None
    depth_scale: float | None
    rgb: np.ndarray | None
    intrinsics: CameraIntrinsics
    stamp_ns: int = 0
    frame_id: str = "camera_color_optical_frame"

    def depth_m(self) -> np.ndarray:
        """(H, W) float64 depth in metres (units times the scale, exactly), holes as they were (0 or NaN)."""
        if self.depth is None:
            raise ValueError("this frame has no depth: a grasp's 3D position needs it")
        d = np.asarray(self.depth).astype(np.float64)
        return d if self.depth_scale is None else d * float(self.depth_scale)


@dataclasses.dataclass(frozen=True, eq=False)
class LocatedGrasps:
    """The detection of one frame and its grasps with a valid depth, best first: pixel grasps (full-frame
    pixels), the depth each was deprojected at (m) and the pose (`RobotGrasp`) in `frame_id` (the base frame
    when a base <- camera transform was given, else the camera's optical frame)."""

    detection: object  # jaxgrasp.detect.Detection
    pixel_grasps: list[Grasp]
    depths: list[float]
    poses: list[RobotGrasp]
    frame_id: str
    dropped: int  # detected grasps with no valid depth within WIDE_DEPTH_WINDOW_PX of their centre


def grasp_depth(depth_m: np.ndarray, grasp) -> float | None:
    """The depth (m) a grasp is deprojected at: `depth_at` over 5x5 pixels, else over 17x17, else None."""
    for radius in (DEPTH_WINDOW_PX, WIDE_DEPTH_WINDOW_PX):
        try:
            return depth_at(depth_m, grasp.x, grasp.y, radius=radius)
        except ValueError:
            continue
    return None


def locate_grasps(detector, frame: CameraFrame, *, T_base_camera=None, base_frame: str | None = None,
                  max_grasps: int = 5) -> LocatedGrasps:
    """Detect on `frame` and put every grasp into the base frame (T_base_camera, 4x4) or, without it, into
    the camera frame. `base_frame` names the frame of T_base_camera (required with it)."""
    if frame.depth is None:
        raise ValueError("a frame without depth cannot be located: grasp poses need the measured depth")
    if T_base_camera is None:
        T, frame_id = np.eye(4), frame.frame_id
    else:
        if not base_frame:
            raise ValueError("T_base_camera was given without the name of its base frame (base_frame)")
        T, frame_id = as_transform(T_base_camera, "T_base_camera"), base_frame
    detection = detector.detect_frame(frame.depth, frame.rgb, max_grasps=max_grasps, depth_scale=frame.depth_scale)
    depth_m = frame.depth_m()
    kept, depths, poses = [], [], []
    for g in detection.grasps:
        z = grasp_depth(depth_m, g)
        if z is None:
            continue
        kept.append(g)
        depths.append(z)
        poses.append(pixel_grasp_in_base(g, z, frame.intrinsics, T, np.eye(4)))
    return LocatedGrasps(detection=detection, pixel_grasps=kept, depths=depths, poses=poses, frame_id=frame_id,
                         dropped=len(detection.grasps) - len(kept))


def read_base_from_camera(path) -> tuple[np.ndarray, str | None]:
    """(T_base_camera, base frame name or None) of a JSON file: a pose (a 4x4 row-major matrix, or
    {"position": [x, y, z], "quaternion": [x, y, z, w]}) or {"T_base_camera": POSE, "base_frame": NAME}.
    T_base_camera maps camera (optical) frame points into the base frame; for an eye-in-hand camera it is
    T_base_end @ T_end_cam at the moment of the frame (train.calibrate gives T_end_cam)."""

    from jaxgrasp.robot.files import read_json_file
    from jaxgrasp.robot.transforms import pose_from_json

    path, data = read_json_file(path, "base <- camera transform file")
    frame = None
    if isinstance(data, dict) and "T_base_camera" in data:
        frame = data.get("base_frame")
        if frame is not None and not isinstance(frame, str):
            raise ValueError(f"{path}: base_frame must be a frame name (a string), got {frame!r}")
        data = data["T_base_camera"]
    elif isinstance(data, dict) and "position" not in data:
        raise ValueError(f"{path}: expected a pose (4x4 matrix or position/quaternion) or an object with "
                         f"'T_base_camera' (and optionally 'base_frame'); keys found: {sorted(data)}")
    return pose_from_json(data, f"{path}: T_base_camera"), frame
