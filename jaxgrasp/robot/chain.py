"""base <- end effector <- camera <- grasp: the gripper pose a robot controller can take.

T_base_grasp = T_base_end @ T_end_cam @ T_cam_grasp, with T_base_end the end-effector pose at the moment the
image was taken (read it from the robot with the frame: the camera moves with the hand), T_end_cam from
`calibrate_hand_eye` and T_cam_grasp from `grasp_pose_in_camera`.

RobotGrasp maps one-to-one onto common ROS grasp messages, so a ROS node only copies fields (no ROS import here):

  RobotGrasp          geometry_msgs/PoseStamped   moveit_msgs/Grasp                 gpd_ros/GraspConfig
  position (m)        pose.position.{x,y,z}       grasp_pose.pose.position          position
  quaternion (x,y,z,w) pose.orientation.{x,y,z,w} grasp_pose.pose.orientation       (from the axes below)
  approach = R[:, 2]                              pre_grasp_approach.direction      approach
  closing  = R[:, 0]                                                                binormal
  jaw      = R[:, 1]                                                                axis
  width (m)                                       grasp_posture (gripper-specific   width
                                                  finger joints, e.g. width/2 each)
  quality                                         grasp_quality                     score
  header.frame_id: your base frame (e.g. "panda_link0", "base_link"); the pose is in it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.robot.camera import CameraGrasp, CameraIntrinsics, grasp_pose_in_camera
from jaxgrasp.robot.transforms import as_transform, matrix_to_quaternion


@dataclasses.dataclass(frozen=True, eq=False)
class RobotGrasp:
    """A grasp in the robot base frame: position (3,) metres, quaternion (x, y, z, w) with w >= 0,
    rotation (3, 3) whose columns are the closing, jaw and approach axes, width (m), quality (or None)."""

    position: np.ndarray
    quaternion: np.ndarray
    rotation: np.ndarray
    width: float
    quality: float | None = None

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def closing(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def matrix(self) -> np.ndarray:
        """T_base_grasp as a 4x4 matrix."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.position
        return T

    def ros_fields(self) -> dict:
        """Plain-dict fields of geometry_msgs/Pose ('pose') and gpd_ros/GraspConfig ('approach', 'binormal',
        'axis', 'width', 'score'), ready to copy into messages."""
        xyz = lambda v: dict(zip("xyz", map(float, v)))  # noqa: E731
        return {
            "pose": {"position": xyz(self.position), "orientation": dict(zip("xyzw", map(float, self.quaternion)))},
            "approach": xyz(self.rotation[:, 2]), "binormal": xyz(self.rotation[:, 0]),
            "axis": xyz(self.rotation[:, 1]),
            "width": float(self.width), "score": None if self.quality is None else float(self.quality),
        }


def grasp_in_base(T_base_end, T_end_cam, camera_grasp: CameraGrasp, *, tool_offset: float = 0.0) -> RobotGrasp:
    """The camera-frame grasp carried to the base frame: T_base_end @ T_end_cam @ camera_grasp.pose.

    tool_offset (metres): the returned position is moved back by it along the approach axis. Leave 0 when
    the controller takes the pose of the fingertip centre (the TCP); set it to the TCP's distance ahead of
    the frame the controller moves (e.g. the flange, when that frame's z is the approach) otherwise.
    """
    T = as_transform(T_base_end, "T_base_end") @ as_transform(T_end_cam, "T_end_cam") @ as_transform(
        camera_grasp.pose, "camera_grasp.pose")
    R = T[:3, :3].copy()
    p = T[:3, 3] - float(tool_offset) * R[:, 2]
    q = matrix_to_quaternion(R)
    for a in (p, q, R):
        a.flags.writeable = False
    return RobotGrasp(p, q, R, float(camera_grasp.width), camera_grasp.quality)


def pixel_grasp_in_base(grasp, depth: float, intrinsics: CameraIntrinsics, T_base_end, T_end_cam, *,
                        depth_offset: float = 0.0, tool_offset: float = 0.0) -> RobotGrasp:
    """One call from a detected pixel grasp (jaxgrasp.grasp.Grasp or alike) and its depth (m) to the base frame."""
    camera_grasp = grasp_pose_in_camera(grasp, depth, intrinsics, depth_offset=depth_offset)
    return grasp_in_base(T_base_end, T_end_cam, camera_grasp, tool_offset=tool_offset)
