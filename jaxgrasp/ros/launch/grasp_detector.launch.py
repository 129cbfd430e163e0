"""Launch the jaxgrasp grasp detector node (jaxgrasp/ros/node.py) beside a camera driver.

    ros2 launch jaxgrasp/ros/launch/grasp_detector.launch.py export:=/path/cornell.onnx
    ros2 launch jaxgrasp/ros/launch/grasp_detector.launch.py export:=/path/cornell.onnx use_tf:=true \
        base_frame:=panda_link0 depth_topic:=/camera/camera/aligned_depth_to_color/image_raw

Every argument is a node parameter (see jaxgrasp.ros.node); those left empty keep the node's default
(rgb_topic:=none: depth only). The
node runs as `python3 -m jaxgrasp.ros.node` (jaxgrasp is a pip package, not an ament package), so start
this from an environment where both ROS 2 (source /opt/ros/<distro>/setup.bash) and jaxgrasp are installed;
`python:=/path/to/venv/bin/python` picks the interpreter.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.substitutions import LaunchConfiguration

PARAMETERS = ("export", "ckpt", "pretrained", "runtime", "threshold", "max_grasps", "flip_average", "depth_topic",
              "rgb_topic", "info_topic", "use_tf", "base_frame", "base_from_camera", "sync_slop", "tf_timeout",
              "frame_timeout", "on_timeout")


def _node(context):
    args = []
    for name in PARAMETERS:
        value = context.perform_substitution(LaunchConfiguration(name))
        if value != "":
            args += ["-p", f"{name}:={value}"]
    python = context.perform_substitution(LaunchConfiguration("python"))
    return [ExecuteProcess(cmd=[python, "-m", "jaxgrasp.ros.node", "--ros-args", *args], output="screen",
                           name="grasp_detector")]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value="", description=f"node parameter {name} (empty: its default)")
         for name in PARAMETERS]
        + [DeclareLaunchArgument("python", default_value="python3", description="interpreter with jaxgrasp"),
           OpaqueFunction(function=_node)])
