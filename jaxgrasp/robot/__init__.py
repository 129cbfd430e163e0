"""From pixels to the robot: camera model, hand-eye calibration and the base <- end <- camera <- grasp chain.

numpy, scipy and OpenCV only (no jax), so it runs on a robot PC that has only torch for inference:

    K = CameraIntrinsics(fx, fy, cx, cy)                 # or REALSENSE_D435_640X480 (typical, not calibrated)
    T_end_cam = calibrate_hand_eye(end_poses, marker_poses)   # once; see python -m train.calibrate
    g = pixel_grasp_in_base(grasp, depth_at(depth_m, grasp.x, grasp.y), K, T_base_end, T_end_cam)
    g.position, g.quaternion, g.width, g.quality         # -> PoseStamped / moveit_msgs/Grasp / GraspConfig

Conventions are in jaxgrasp.robot.camera (pixels, angles, grasp frame) and jaxgrasp.robot.transforms
(T_a_b maps frame-b points into frame a; quaternions x, y, z, w).
"""

from jaxgrasp.robot.camera import (
    REALSENSE_D435_640X480,
    CameraGrasp,
    CameraIntrinsics,
    depth_at,
    grasp_pose_in_camera,
    grasp_rotation,
)
from jaxgrasp.robot.chain import RobotGrasp, grasp_in_base, pixel_grasp_in_base
from jaxgrasp.robot.handeye import (
    HandEyeError,
    HandEyeResiduals,
    calibrate_hand_eye,
    hand_eye_residuals,
    opencv_hand_eye,
    opencv_robot_world_hand_eye,
)
from jaxgrasp.robot.transforms import (
    as_transform,
    invert,
    make_transform,
    matrix_to_quaternion,
    pose_from_json,
    pose_to_json,
    quaternion_to_matrix,
    transform_error,
)

__all__ = [
    "REALSENSE_D435_640X480", "CameraGrasp", "CameraIntrinsics", "HandEyeError", "HandEyeResiduals", "RobotGrasp",
    "as_transform", "calibrate_hand_eye", "depth_at", "grasp_in_base", "grasp_pose_in_camera", "grasp_rotation",
    "hand_eye_residuals", "invert", "make_transform", "matrix_to_quaternion", "opencv_hand_eye",
    "opencv_robot_world_hand_eye",
    "pixel_grasp_in_base", "pose_from_json", "pose_to_json", "quaternion_to_matrix", "transform_error",
]
