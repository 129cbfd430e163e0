"""The ROS 2 grasp detector node: camera topics in, grasp poses and markers out, live.

    python -m jaxgrasp.ros.node --ros-args -p export:=/path/cornell.onnx [-p use_tf:=true -p base_frame:=base_link]
    ros2 launch jaxgrasp/ros/launch/grasp_detector.launch.py export:=/path/cornell.onnx use_tf:=true

Subscribes (synchronised by header stamp, message_filters.ApproximateTimeSynchronizer) to the depth image
registered to the colour image, its camera info and the colour image (the defaults are realsense-ros 4.x's
``rs_launch.py align_depth.enable:=true`` topics), and publishes on ~/grasp (geometry_msgs/PoseStamped, the
best grasp), ~/grasps (geometry_msgs/PoseArray, best first) and ~/markers (visualization_msgs/MarkerArray)
with the depth image's stamp. Every frame goes through `jaxgrasp.ros.pipeline.process_messages`, the very
function `train.ros_bag` runs on bags (and the tests check), with messages built by `RclpyFactory`.

Frames: without use_tf and base_from_camera the poses are in the camera's optical frame (the depth
image's frame_id). use_tf:=true looks up base_frame <- camera frame in TF2 at the image's stamp (an
eye-in-hand camera moves: the robot driver and the hand-eye result, e.g. a static transform from
train.calibrate's T_end_cam, put it in TF). base_from_camera:=T.json uses a fixed transform instead.

Parameters: export | ckpt | pretrained (model; an export runs without JAX, a shipped model by name on
`runtime`: auto, the fastest installed, or jax / onnxruntime), threshold (0.2), max_grasps (5), flip_average
(false: also run the mirror image and decode the average, two forward passes), depth_topic, rgb_topic ('' or
'none' for depth only), info_topic ('' = camera_info beside the depth topic), use_tf (false), base_frame ('':
the base_from_camera file's, else base_link), base_from_camera (''), sync_slop (0.02 s), tf_timeout (0.1 s),
frame_timeout (2.0 s; 0: never), on_timeout ('wait' or 'exit').

Keeping up (`jaxgrasp.ros.worker`, `jaxgrasp.stream`): the subscriber callback only hands the synced messages
to a one-frame slot; one worker thread detects on the newest frame and drops the ones it had no time for
(counted), so nothing queues and a frame's grasps are at most about two detections old. A frame of zeros or
NaNs, a wrong encoding, a missing camera info, a stamp older than the last frame's, a missing transform or a
detector exception skips that frame with one log line and a count; a camera silent for frame_timeout seconds
is one line, then a wait or (on_timeout:=exit) the node's exit with status 1.

rclpy, message_filters, tf2_ros and the message packages come from the ROS 2 installation (source its
setup.bash in the environment where jaxgrasp is installed); they are imported when the node starts.
"""

from __future__ import annotations

import sys
import threading

from jaxgrasp.ros.pipeline import DEFAULT_DEPTH_TOPIC, DEFAULT_RGB_TOPIC, NODE_NAME, GraspSettings, Topics

PARAMETERS = {  # name: default (the type follows the default)
    "export": "", "ckpt": "", "pretrained": "", "runtime": "auto", "threshold": 0.2, "max_grasps": 5,
    "flip_average": False, "depth_topic": DEFAULT_DEPTH_TOPIC, "rgb_topic": DEFAULT_RGB_TOPIC, "info_topic": "",
    "use_tf": False, "base_frame": "", "base_from_camera": "", "sync_slop": 0.02, "tf_timeout": 0.1,
    "frame_timeout": 2.0, "on_timeout": "wait",
}


def make_node(detector=None, *, node_name: str = NODE_NAME, **node_options):
    """The node (an rclpy Node); `detector` overrides the export/ckpt parameters (tests, embedding)."""
    import message_filters
    import rclpy
    import rclpy.duration
    import rclpy.node
    import rclpy.qos
    import rclpy.time
    from geometry_msgs.msg import PoseArray, PoseStamped
    from sensor_msgs.msg import CameraInfo, Image
    from visualization_msgs.msg import MarkerArray

    from jaxgrasp.ros.messages import RclpyFactory, transform_to_matrix
    from jaxgrasp.ros.worker import FrameWorker

    class GraspDetectorNode(rclpy.node.Node):
        def __init__(self):
            super().__init__(node_name, **node_options)
            p = {name: self.declare_parameter(name, default).value for name, default in PARAMETERS.items()}
            self.params = p
            rgb = p["rgb_topic"] if p["rgb_topic"] not in ("", "none") else None
            self.topics = Topics(depth=p["depth_topic"], rgb=rgb, info=p["info_topic"] or None)
            if detector is None:
                from jaxgrasp.commands.model_args import ModelChoice, build_detector

                self.detector = build_detector(ModelChoice(ckpt=p["ckpt"] or None, export=p["export"] or None,
                                                           pretrained=p["pretrained"] or None,
                                                           runtime=p["runtime"], threshold=float(p["threshold"]),
                                                           flip_average=bool(p["flip_average"])))
            else:
                self.detector = detector
            self.T_fixed, file_frame = None, None
            if p["base_from_camera"]:
                from jaxgrasp.camera_grasps import read_base_from_camera

                self.T_fixed, file_frame = read_base_from_camera(p["base_from_camera"])
            self.settings = GraspSettings(max_grasps=int(p["max_grasps"]),
                                          base_frame=p["base_frame"] or file_frame or "base_link")
            self.tf_buffer = None
            if p["use_tf"]:
                import tf2_ros

                self.tf_buffer = tf2_ros.Buffer()
                self.tf_listener = tf2_ros.TransformListener(self.tf_buffer, self)
            self.factory = RclpyFactory()
            self.pub_pose = self.create_publisher(PoseStamped, "~/grasp", 10)
            self.pub_poses = self.create_publisher(PoseArray, "~/grasps", 10)
            self.pub_markers = self.create_publisher(MarkerArray, "~/markers", 10)
            qos = rclpy.qos.qos_profile_sensor_data
            subs = [message_filters.Subscriber(self, Image, self.topics.depth, qos_profile=qos),
                    message_filters.Subscriber(self, CameraInfo, self.topics.info, qos_profile=qos)]
            if self.topics.rgb:
                subs.append(message_filters.Subscriber(self, Image, self.topics.rgb, qos_profile=qos))
            self.sync = message_filters.ApproximateTimeSynchronizer(subs, queue_size=10, slop=float(p["sync_slop"]))
            self.worker = FrameWorker(self.detector, self.factory, publish=self.publish, log=self.get_logger().info,
                                      topics=self.topics, settings=self.settings,
                                      base_from_camera=self.base_from_camera,
                                      frame_timeout=float(p["frame_timeout"]), on_timeout=p["on_timeout"])
            subs[0].registerCallback(self.worker.saw_depth)
            self.sync.registerCallback(self.worker.offer)
            self.stop = threading.Event()
            self.outcome = "stopped"
            self.thread = threading.Thread(target=self.work, name="grasp_detector-worker", daemon=True)
            self.thread.start()
            where = (f"{self.settings.base_frame} (TF)" if p["use_tf"] else self.settings.base_frame
                     if self.T_fixed is not None else "the camera frame")
            rgb = f" + {self.topics.rgb}" if self.topics.rgb else ""
            self.get_logger().info(f"{self.detector.source}: {self.topics.depth} + {self.topics.info}{rgb} -> "
                                   f"~/grasp, ~/grasps, ~/markers in {where}")

        def base_from_camera(self, depth_msg):
            """T_base_camera at the image's stamp (TF2), the fixed one, or None (camera frame)."""
            if self.tf_buffer is None:
                return self.T_fixed
            timeout = rclpy.duration.Duration(seconds=float(self.params["tf_timeout"]))
            t = self.tf_buffer.lookup_transform(self.settings.base_frame, depth_msg.header.frame_id,
                                                rclpy.time.Time.from_msg(depth_msg.header.stamp), timeout=timeout)
            return transform_to_matrix(t.transform)

        def publish(self, out):
            if out.pose is not None:
                self.pub_pose.publish(out.pose)
            self.pub_poses.publish(out.poses)
            self.pub_markers.publish(out.markers)

        def work(self):
            self.outcome = self.worker.run(self.stop)
            self.get_logger().info(f"{self.outcome}: {self.worker.summary()}")
            if self.outcome == "timeout":
                rclpy.try_shutdown()  # ends spin in main(), which exits with status 1

        def destroy_node(self):
            self.stop.set()
            self.worker.close()
            self.thread.join(timeout=5.0)
            return super().destroy_node()

    return GraspDetectorNode()


def main(argv=None) -> int:
    try:
        import rclpy
        import rclpy.executors
    except ImportError:
        print("jaxgrasp.ros.node needs a ROS 2 installation (rclpy): source /opt/ros/<distro>/setup.bash in the "
              "environment where jaxgrasp is installed; without ROS, python -m train.ros_bag runs the same "
              "detection on bags", file=sys.stderr)
        return 2
    rclpy.init(args=sys.argv if argv is None else argv)
    node = None
    try:
        node = make_node()
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    except rclpy.executors.ExternalShutdownException:  # the worker's on_timeout: exit
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 1 if node is not None and node.outcome == "timeout" else 0


if __name__ == "__main__":
    sys.exit(main())
