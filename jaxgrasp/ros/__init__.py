"""ROS 2: camera messages in, grasp poses and RViz / Foxglove markers out, for bags and for a live node.

    from jaxgrasp.ros import RosbagsFactory, Topics, GraspSettings, process_messages
    out = process_messages(detector, RosbagsFactory(), depth_msg, info_msg, rgb_msg, T_base_camera=T)
    out.pose, out.poses, out.markers      # PoseStamped (best), PoseArray, MarkerArray

* `jaxgrasp.ros.messages`: sensor_msgs/Image (32FC1, 16UC1, rgb8, bgr8) and CameraInfo <-> arrays and
  `CameraIntrinsics`; `RobotGrasp` -> Pose / PoseStamped / PoseArray / MarkerArray. No ROS import:
  messages are read by field, and built through a factory (`RosbagsFactory` or `RclpyFactory`).
* `jaxgrasp.ros.pipeline`: `process_messages`, the per-frame step shared by the bag path and the node.
* `jaxgrasp.ros.bag`: ROS 2 bags through rosbags (`pip install 'jaxgrasp[ros]'`): `detect_in_bag`
  (`python -m train.ros_bag`), `write_camera_bag`, `read_messages`.
* `jaxgrasp.ros.node`: the rclpy node (needs a ROS 2 installation; rclpy is imported when it starts), and
  `jaxgrasp/ros/launch/grasp_detector.launch.py`.

numpy, scipy and OpenCV only at import (no JAX, no rosbags, no rclpy).
"""

from jaxgrasp.ros.messages import (
                                   RclpyFactory,
                                   RosbagsFactory,
                                   RosMessageError,
                                   camera_info_to_intrinsics,
                                   depth_to_image,
                                   grasp_to_pose,
                                   grasp_to_pose_stamped,
                                   grasps_to_markers,
                                   grasps_to_pose_array,
                                   image_to_depth,
                                   image_to_rgb,
                                   intrinsics_to_camera_info,
                                   rgb_to_image,
)
from jaxgrasp.ros.pipeline import (
                                   OUTPUT_TOPICS,
                                   FrameOutput,
                                   GraspSettings,
                                   Topics,
                                   draw_markers,
                                   frame_from_messages,
                                   process_messages,
)

__all__ = [
    "OUTPUT_TOPICS", "FrameOutput", "GraspSettings", "RclpyFactory", "RosMessageError", "RosbagsFactory", "Topics",
    "camera_info_to_intrinsics", "depth_to_image", "draw_markers", "frame_from_messages", "grasp_to_pose",
    "grasp_to_pose_stamped", "grasps_to_markers", "grasps_to_pose_array", "image_to_depth", "image_to_rgb",
    "intrinsics_to_camera_info", "process_messages", "rgb_to_image",
]
