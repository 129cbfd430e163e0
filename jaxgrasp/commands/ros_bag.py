"""Detect grasps in the camera topics of a ROS 2 bag (MCAP or sqlite3) and write them to a new bag.

    python -m train.ros_bag                          # a demo camera bag of synthetic scenes, then detection
    python -m train.ros_bag --bag IN --out OUT [--ckpt DIR | --export FILE]
        [--depth-topic T --rgb-topic T --info-topic T] [--base-from-camera T.json --base-frame NAME]

Reads the depth image (32FC1 metres or 16UC1 millimetres, registered to the colour image), the colour
image (rgb8 / bgr8) and the depth image's camera info, pairs them by header stamp, detects on every pair
and writes, with the depth image's stamp, /grasp_detector/grasp (geometry_msgs/PoseStamped, best grasp),
/grasp_detector/grasps (geometry_msgs/PoseArray, best first) and /grasp_detector/markers
(visualization_msgs/MarkerArray: gripper outlines coloured by quality, for RViz and Foxglove), in the camera
frame, or in the base frame with --base-from-camera. The input topics are copied too (--grasps-only: not).
Prints one summary line (frames, grasps, frames per second). The ROS 2 node (jaxgrasp/ros/node.py) runs
the same per-frame step on live topics.

--save DIR keeps the paired frames (every one, or --save-every N / --save-interval S in the bag's stamps) as
an unlabelled data set for `python -m train.label DIR` (`jaxgrasp.capture`).

Without --bag a camera bag is written first (--demo-bag), from --depth/--rgb files or from synthetic
scenes, with a camera info of typical D435 intrinsics (demo values, not a calibration).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

from jaxgrasp.commands import prog_name
from jaxgrasp.commands.model_args import add_model_arguments, build_detector, model_choice

DEMO_DIR = pathlib.Path("checkpoints/ros_demo")


@dataclasses.dataclass(frozen=True)
class RosBagConfig:
    bag: str | None = None
    out: str | None = None
    depth_topic: str | None = None
    rgb_topic: str | None = None
    info_topic: str | None = None
    base_from_camera: str | None = None
    base_frame: str | None = None
    max_grasps: int = 5
    sync_tolerance: float = 0.02
    storage: str | None = None
    grasps_only: bool = False
    png: str | None = None
    overwrite: bool = False
    depth: str | None = None
    rgb: str | None = None
    depth_scale: float | None = None
    demo_bag: str = str(DEMO_DIR / "camera")
    demo_frames: int = 3
    save: str | None = None
    save_every: int = 0
    save_interval: float = 0.0


def parser() -> argparse.ArgumentParser:
    from jaxgrasp.ros.pipeline import DEFAULT_DEPTH_TOPIC, DEFAULT_RGB_TOPIC

    d = RosBagConfig()
    p = argparse.ArgumentParser(prog=prog_name("ros_bag"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bag", default=d.bag, help="input ROS 2 bag: a rosbag2 directory or a .mcap / .db3 file "
                                                "(default: write and use a demo bag, see --demo-bag)")
    p.add_argument("--out", default=d.out, help="output bag directory (default: <bag>_grasps; demo: "
                                                f"{DEMO_DIR / 'grasps'})")
    add_model_arguments(p)
    p.add_argument("--depth-topic", default=d.depth_topic, help=f"depth image topic (default: {DEFAULT_DEPTH_TOPIC})")
    p.add_argument("--rgb-topic", default=d.rgb_topic,
                   help=f"colour image topic, '' for none (default: {DEFAULT_RGB_TOPIC})")
    p.add_argument("--info-topic", default=d.info_topic,
                   help="camera info of the depth image (default: camera_info beside the depth topic)")
    p.add_argument("--base-from-camera", default=d.base_from_camera,
                   help="JSON of T_base_camera (a 4x4 matrix, position + quaternion, or {\"T_base_camera\": ..., "
                        "\"base_frame\": NAME}): poses in the base frame (default: in the camera frame)")
    p.add_argument("--base-frame", default=d.base_frame,
                   help="frame id of the poses with --base-from-camera (default: the file's base_frame, else "
                        "base_link)")
    p.add_argument("--max-grasps", type=int, default=d.max_grasps, help="grasps per frame (default: %(default)s)")
    p.add_argument("--sync-tolerance", type=float, default=d.sync_tolerance,
                   help="largest depth-colour stamp difference of a pair, seconds (default: %(default)s)")
    p.add_argument("--storage", choices=("mcap", "sqlite3"), default=d.storage,
                   help="output storage (default: the input's)")
    p.add_argument("--grasps-only", action="store_true", help="do not copy the input topics into the output bag")
    p.add_argument("--png", default=d.png, help="folder for PNGs of the markers projected into the colour image, "
                                                "one per frame (demo default: checkpoints/ros_demo/png)")
    p.add_argument("--overwrite", action="store_true", help="replace --out (and the demo bag) if they exist")
    from jaxgrasp.capture import add_save_arguments

    add_save_arguments(p, clock="the depth images' header stamps")
    demo = p.add_argument_group("demo bag (without --bag)")
    demo.add_argument("--depth", default=d.depth, help="depth file of the demo bag's one frame (as train.predict)")
    demo.add_argument("--rgb", default=d.rgb, help="RGB file of the demo bag's one frame")
    demo.add_argument("--depth-scale", type=float, default=d.depth_scale,
                      help="metres per unit of an integer --depth file (e.g. 0.001)")
    demo.add_argument("--demo-bag", default=d.demo_bag, help="where the demo camera bag goes (default: %(default)s)")
    demo.add_argument("--demo-frames", type=int, default=d.demo_frames,
                      help="synthetic scenes in the demo bag without --depth/--rgb (default: %(default)s)")
    return p


def parse_args(argv=None):
    a = parser().parse_args(argv)
    return RosBagConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(RosBagConfig)}), model_choice(a)


def demo_frames(cfg: RosBagConfig):
    """[(depth in metres, rgb or None)] and a description of the demo bag's frames."""
    import numpy as np

    if cfg.depth or cfg.rgb:
        from jaxgrasp.data.images import read_rgb
        from jaxgrasp.frames import read_depth_file

        if not cfg.depth:
            raise ValueError("a demo bag needs --depth (the grasp poses need depth); --rgb alone is not enough")
        depth = read_depth_file(cfg.depth)
        if np.issubdtype(depth.dtype, np.integer):
            if cfg.depth_scale is None:
                raise ValueError(f"{cfg.depth}: integer depth; pass --depth-scale (e.g. 0.001 for millimetres)")
            depth = depth.astype(np.float32) * np.float32(cfg.depth_scale)
        rgb = read_rgb(cfg.rgb) if cfg.rgb else None
        return [(depth, rgb)], f"the frame {cfg.depth}" + (f" + {cfg.rgb}" if cfg.rgb else "")
    from jaxgrasp.data.synthetic import generate_sample

    scenes = [generate_sample(seed, 0) for seed in range(cfg.demo_frames)]
    h, w = scenes[0].depth.shape
    return [(s.depth, s.rgb) for s in scenes], f"{len(scenes)} synthetic {w}x{h} scenes (seeds 0..{len(scenes) - 1})"


def demo_intrinsics(shape):
    """Typical D435 colour intrinsics (fx = fy = 615 px at 640x480) scaled to a frame of `shape`."""
    from jaxgrasp.robot import REALSENSE_D435_640X480 as K
    from jaxgrasp.robot.camera import CameraIntrinsics

    h, w = shape[:2]
    s = w / 640.0
    return CameraIntrinsics(K.fx * s, K.fy * s, (w - 1) / 2.0, (h - 1) / 2.0, w, h)


def main(argv=None) -> int:
    cfg, choice = parse_args(argv)
    try:
        from jaxgrasp.ros.bag import detect_in_bag, write_camera_bag
        from jaxgrasp.ros.pipeline import GraspSettings, Topics
    except ImportError as exc:
        print(f"ros_bag: error: {exc}", file=sys.stderr)
        return 2
    defaults = Topics()
    rgb_topic = defaults.rgb if cfg.rgb_topic is None else (cfg.rgb_topic or None)
    topics = Topics(depth=cfg.depth_topic or defaults.depth, rgb=rgb_topic, info=cfg.info_topic)
    bag, out, png = cfg.bag, cfg.out, cfg.png
    try:
        detector = build_detector(choice)
        T, base_frame = None, cfg.base_frame
        if cfg.base_from_camera:
            from jaxgrasp.camera_grasps import read_base_from_camera

            T, file_frame = read_base_from_camera(cfg.base_from_camera)
            base_frame = base_frame or file_frame or "base_link"
        settings = GraspSettings(max_grasps=cfg.max_grasps, base_frame=base_frame or "base_link")
        if bag is None:
            frames, what = demo_frames(cfg)
            K = demo_intrinsics(frames[0][0].shape)
            bag = write_camera_bag(cfg.demo_bag, frames, K, topics=topics, depth_encoding="16UC1",
                                   overwrite=cfg.overwrite or pathlib.Path(cfg.demo_bag).parent == DEMO_DIR)
            out = out or str(DEMO_DIR / "grasps")
            png = png or str(DEMO_DIR / "png")
            print(f"no --bag: wrote the demo camera bag {bag} from {what}: {topics.depth} (16UC1 mm), "
                  f"{topics.rgb} (rgb8), {topics.info} (typical D435 intrinsics fx={K.fx:.0f}, demo values)")
        out = out or str(pathlib.Path(bag).with_name(pathlib.Path(bag).name.split(".")[0] + "_grasps"))
        from jaxgrasp.capture import writer_from_args

        capture = writer_from_args(cfg.save, cfg.save_every, cfg.save_interval, default_every=1)
        callbacks = [f for f in (_png_writer(png, T) if png else None, _capture(capture) if capture else None) if f]
        on_frame = (lambda k, result: [f(k, result) for f in callbacks]) if callbacks else None
        summary = detect_in_bag(bag, out, detector, topics, settings, T_base_camera=T, storage=cfg.storage,
                                copy_inputs=not cfg.grasps_only, sync_tolerance_s=cfg.sync_tolerance,
                                overwrite=cfg.overwrite or (cfg.bag is None and cfg.out is None), on_frame=on_frame)
    except (ValueError, OSError, ImportError) as exc:  # RosMessageError, BagError, ModelError, FrameError: ValueErrors
        print(f"ros_bag: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # rosbags' own reader/writer errors
        if type(exc).__module__.startswith("rosbags"):
            print(f"ros_bag: error: {bag}: {exc}", file=sys.stderr)
            return 2
        raise
    print(f"ran {detector.source}")
    print(summary.line())
    if png:
        print(f"markers drawn into {png}/frame_*.markers.png")
    if capture is not None:
        print(f"kept {len(capture.saved)} frames ({capture.policy}) in {capture.folder}; label them with "
              f"python -m train.label {capture.folder}")
    return 0


def _capture(writer):
    """on_frame callback: offer each frame to the CaptureWriter, timed by its header stamp."""
    return lambda k, result: writer.offer(result.frame, result.frame.stamp_ns * 1e-9)


def _png_writer(folder, T_base_camera):
    """on_frame callback: the frame's markers projected into its colour image (or a grey depth view)."""
    import numpy as np

    from jaxgrasp.data.images import depth_to_rgb, write_rgb
    from jaxgrasp.robot.transforms import invert
    from jaxgrasp.ros.pipeline import draw_markers

    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    T_camera_frame = None if T_base_camera is None else invert(T_base_camera)

    def write(k, result):
        frame = result.frame
        background = frame.rgb if frame.rgb is not None else depth_to_rgb(np.nan_to_num(frame.depth_m()))
        write_rgb(folder / f"frame_{k:04d}.markers.png",
                  draw_markers(background, result.markers, frame.intrinsics, T_camera_frame))

    return write


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
