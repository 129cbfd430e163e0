"""Detect grasps live on a RealSense camera: depth aligned to colour, the grasps drawn on every frame.

    python -m train.live --camera realsense [--serial S] [--ckpt DIR | --export FILE] [--out DIR]
    python -m train.live --camera software [--depth FILE --rgb FILE] --frames 10 --out DIR   # no camera

Each frame: depth aligned to the colour image (rs.align), the colour stream's intrinsics and the depth
frame's scale as the device reports them, detection (the checkpoint's crop and normalisation), each grasp
deprojected into the camera's optical frame (metres; with --base-from-camera, into the base frame). The
grasps are drawn in a window where a display exists ('q' or Ctrl-C stops), else (or with --out) written to
DIR as PNGs plus grasps.jsonl (one line per frame). Frames per second are printed once a second.

Keeping up (`jaxgrasp.stream`): a reader thread takes frames as the camera delivers them and the loop detects
on the newest, dropping those it had no time for (counted, never queued). A frame of zeros or NaNs, a stamp
older than the last frame's or a detector exception skips that frame with one line and a count; a camera
silent for --frame-timeout seconds is one line, then the end of the run (--on-timeout exit, exit status 1)
or a wait (--on-timeout wait).

--save DIR keeps frames as an unlabelled data set for `python -m train.label DIR` (`jaxgrasp.capture`):
with a window, the frames you keep with 's' (or --save-every N / --save-interval S); without one, every
frame unless a policy flag says otherwise.

--camera software streams frames through librealsense's software device (the same syncer, align and
frame code as a camera, without one): the --depth/--rgb files, or synthetic scenes, with known intrinsics
and depth scale (--software-fx ... --software-depth-scale).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import time

from jaxgrasp.commands import prog_name
from jaxgrasp.commands.model_args import add_model_arguments, build_detector, model_choice

WINDOW = "jaxgrasp live"


@dataclasses.dataclass(frozen=True)
class LiveConfig:
    camera: str = "realsense"
    serial: str | None = None
    width: int = 640
    height: int = 480
    fps: int = 30
    out: str | None = None
    frames: int = 0
    max_grasps: int = 5
    png_every: int = 1
    base_from_camera: str | None = None
    display: str = "auto"
    depth: str | None = None
    rgb: str | None = None
    depth_scale: float | None = None
    software_fx: float = 612.3
    software_fy: float = 611.9
    software_cx: float | None = None
    software_cy: float | None = None
    software_depth_scale: float = 0.00025
    save: str | None = None
    save_every: int = 0
    save_interval: float = 0.0
    frame_timeout: float = 5.0
    on_timeout: str = "exit"


def parse_args(argv=None):
    d = LiveConfig()
    p = argparse.ArgumentParser(prog=prog_name("live"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--camera", choices=("realsense", "software"), default=d.camera,
                   help="realsense: a connected camera; software: librealsense's software device "
                        "(default: %(default)s)")
    p.add_argument("--serial", default=d.serial, help="serial number of the RealSense to use (default: the first)")
    p.add_argument("--width", type=int, default=d.width, help="stream width (default: %(default)s)")
    p.add_argument("--height", type=int, default=d.height, help="stream height (default: %(default)s)")
    p.add_argument("--fps", type=int, default=d.fps, help="stream rate (default: %(default)s)")
    add_model_arguments(p)
    p.add_argument("--out", default=d.out, help="folder for PNGs and grasps.jsonl (default without a display: "
                                                "checkpoints/live)")
    p.add_argument("--frames", type=int, default=d.frames, help="stop after N frames (default: 0, until Ctrl-C; "
                                                                "software camera: 10)")
    p.add_argument("--max-grasps", type=int, default=d.max_grasps, help="grasps per frame (default: %(default)s)")
    p.add_argument("--png-every", type=int, default=d.png_every, help="with --out, a PNG every N frames "
                                                                      "(default: %(default)s)")
    p.add_argument("--base-from-camera", default=d.base_from_camera,
                   help="JSON of T_base_camera (as train.ros_bag): positions printed in the base frame")
    p.add_argument("--display", choices=("auto", "yes", "no"), default=d.display,
                   help="a window (needs a display and an OpenCV with GUI support; default: %(default)s)")
    p.add_argument("--frame-timeout", type=float, default=d.frame_timeout,
                   help="seconds without a frame that count as a silent camera (default: %(default)s)")
    p.add_argument("--on-timeout", choices=("exit", "wait"), default=d.on_timeout,
                   help="a silent camera ends the run (exit status 1) or is waited for (default: %(default)s)")
    from jaxgrasp.capture import add_save_arguments

    add_save_arguments(p, clock="wall clock")
    sw = p.add_argument_group("software camera")
    sw.add_argument("--depth", default=d.depth, help="depth file it streams (as train.predict; default: synthetic)")
    sw.add_argument("--rgb", default=d.rgb, help="RGB file it streams (default: synthetic, or grey from the depth)")
    sw.add_argument("--depth-scale", type=float, default=d.depth_scale, help="metres per unit of an integer --depth")
    for name, v in (("fx", d.software_fx), ("fy", d.software_fy), ("cx", None), ("cy", None)):
        sw.add_argument(f"--software-{name}", type=float, default=v,
                        help=f"its intrinsics {name} (default: {v if v is not None else 'the image centre'})")
    sw.add_argument("--software-depth-scale", type=float, default=d.software_depth_scale,
                    help="its depth units, metres (default: %(default)s)")
    a = p.parse_args(argv)
    return LiveConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(LiveConfig)}), model_choice(a)


def software_frames(cfg: LiveConfig):
    """[(depth in metres, rgb)] the software camera streams, and what they are."""
    import numpy as np

    if cfg.depth:
        from jaxgrasp.data.images import depth_to_rgb, read_rgb
        from jaxgrasp.frames import read_depth_file

        depth = read_depth_file(cfg.depth)
        if np.issubdtype(depth.dtype, np.integer):
            if cfg.depth_scale is None:
                raise ValueError(f"{cfg.depth}: integer depth; pass --depth-scale (e.g. 0.001 for millimetres)")
            depth = depth.astype(np.float32) * np.float32(cfg.depth_scale)
        rgb = read_rgb(cfg.rgb) if cfg.rgb else depth_to_rgb(depth)
        return [(depth, rgb)], cfg.depth
    from jaxgrasp.data.synthetic import generate_sample

    scenes = [generate_sample(seed, 0) for seed in range(3)]
    return [(s.depth, s.rgb) for s in scenes], "3 synthetic scenes"


def open_camera(cfg: LiveConfig):
    from jaxgrasp.realsense import RealSenseCamera, SoftwareCamera
    from jaxgrasp.robot.camera import CameraIntrinsics

    if cfg.camera == "realsense":
        return RealSenseCamera(cfg.serial, cfg.width, cfg.height, cfg.fps).start(), None
    frames, what = software_frames(cfg)
    h, w = frames[0][0].shape[:2]
    K = CameraIntrinsics(cfg.software_fx, cfg.software_fy, (w - 1) / 2 if cfg.software_cx is None else cfg.software_cx,
                         (h - 1) / 2 if cfg.software_cy is None else cfg.software_cy, w, h)
    return SoftwareCamera(frames, K, cfg.software_depth_scale, cfg.fps).start(), what


def window_available(choice: str) -> bool:
    """Whether cv2 can open a window (a display, and OpenCV built with GUI support: opencv-python-headless,
    this package's default, is not)."""
    if choice == "no":
        return False
    import cv2

    if choice == "auto" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return False
    try:
        cv2.namedWindow(WINDOW, cv2.WINDOW_NORMAL)
        return True
    except cv2.error as exc:
        if choice == "yes":
            raise RuntimeError(f"cannot open a window: {str(exc).strip().splitlines()[-1]} (OpenCV without GUI "
                               f"support: pip install opencv-python; or use --out DIR)") from None
        return False


def frame_record(k: int, frame, located) -> dict:
    from jaxgrasp.detect import grasps_to_json

    return {"frame": k, "stamp_ns": frame.stamp_ns, "frame_id": located.frame_id, "depth_scale": frame.depth_scale,
            "intrinsics": dataclasses.asdict(frame.intrinsics), "grasps": [
                dict(g, depth_m=z, position=p.position.tolist(), quaternion=p.quaternion.tolist(), width_m=p.width)
                for g, z, p in zip(grasps_to_json(located.pixel_grasps), located.depths, located.poses)]}


def run(cfg: LiveConfig, detector, camera, *, show: bool, out: pathlib.Path | None, T=None, base_frame=None,
        log=print, capture=None) -> dict:
    """The loop: read, locate, draw, show or write, keep frames for `capture` (a `CaptureWriter`); returns
    counts. Ctrl-C (KeyboardInterrupt) ends it."""
    import cv2

    from jaxgrasp.camera_grasps import locate_grasps
    from jaxgrasp.data.images import write_rgb
    from jaxgrasp.detect import draw_detection
    from jaxgrasp.stream import CameraReader, FrameGuard, LatestFrame, check_not_empty

    limit = cfg.frames or (10 if cfg.camera == "software" else 0)
    jsonl = open(out / "grasps.jsonl", "w") if out is not None else None
    frames = grasps = 0
    busy, started, last = 0.0, time.monotonic(), time.monotonic()
    stopped = "frame limit"
    slot = LatestFrame()
    guard = FrameGuard(log=lambda line: log(f"live: {line}"), clock=time.monotonic_ns)
    reader = CameraReader(camera.read, slot, log=lambda line: log(f"live: {line}"))

    def locate(frame):
        check_not_empty(frame.depth, frame.rgb, where=f"frame stamped {frame.stamp_ns / 1e9:.3f} s")
        return locate_grasps(detector, frame, T_base_camera=T, base_frame=base_frame, max_grasps=cfg.max_grasps)

    silent_since = time.monotonic()
    try:
        reader.start()
        while not limit or frames < limit:
            item = slot.take(timeout=min(cfg.frame_timeout, 0.5) if cfg.frame_timeout > 0 else None)
            if item is None:
                waited = time.monotonic() - silent_since
                if cfg.frame_timeout > 0 and waited >= cfg.frame_timeout:
                    line = f"live: no frame from {camera.name} for {waited:.1f} s"
                    if cfg.on_timeout == "exit":
                        log(f"{line}; stopping (--on-timeout exit)")
                        stopped = "camera silent"
                        break
                    log(f"{line}; waiting (--on-timeout wait)")
                    silent_since = time.monotonic()
                continue
            silent_since = time.monotonic()
            arrived, frame = item
            t0 = time.perf_counter()
            located = guard.run(frame.stamp_ns, lambda frame=frame: locate(frame), since_ns=arrived)
            busy += time.perf_counter() - t0
            if located is None:
                continue
            if capture is not None:
                capture.offer(frame, time.monotonic())
            frames += 1
            grasps += len(located.poses)
            drawn = draw_detection(frame.rgb, located.detection)
            if jsonl is not None:
                jsonl.write(json.dumps(frame_record(frames - 1, frame, located)) + "\n")
                if (frames - 1) % max(cfg.png_every, 1) == 0:
                    write_rgb(out / f"frame_{frames - 1:06d}.png", drawn)
            if show:
                cv2.imshow(WINDOW, cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR))
                key = cv2.waitKey(1) & 0xFF
                if key in (ord("q"), 27):
                    stopped = "'q'"
                    break
                if key == ord("s") and capture is not None:
                    log(f"live: kept {capture.save(frame)}")
            now = time.monotonic()
            if now - last >= 1.0 or frames == 1 or frames == limit:
                best = located.poses[0] if located.poses else None
                where = (f"best at {best.position.round(3).tolist()} m in {located.frame_id}, "
                         f"quality {best.quality:.2f}" if best else "no grasp")
                if frames == 1:
                    K = frame.intrinsics
                    log(f"live: stream {K.width}x{K.height}, intrinsics fx={K.fx:.2f} fy={K.fy:.2f} cx={K.cx:.2f} "
                        f"cy={K.cy:.2f}, depth scale {frame.depth_scale:.6g} m (as the device reports them)")
                log(f"live: frame {frames}, {frames / max(now - started, 1e-9):.1f} frames/s "
                    f"(detection {1000 * busy / frames:.0f} ms), {len(located.poses)} grasps, {where}")
                last = now
    except KeyboardInterrupt:
        stopped = "Ctrl-C"
    finally:
        reader.stop()
        camera.stop()
        if jsonl is not None:
            jsonl.close()
        if show:
            cv2.destroyAllWindows()
    seconds = time.monotonic() - started
    from jaxgrasp.stream import percentile_ms

    return {"frames": frames, "grasps": grasps, "seconds": seconds, "fps": frames / max(seconds, 1e-9),
            "detection_ms": 1000 * busy / max(frames + guard.skipped, 1), "stopped": stopped,
            "dropped": slot.dropped, "skipped": dict(guard.counts), "read_errors": reader.errors,
            "summary": guard.summary(slot.dropped), "latency_ms_median": percentile_ms(guard.latency_ns, 50),
            "latency_ms_p99": percentile_ms(guard.latency_ns, 99),
            "saved": [] if capture is None else list(capture.saved)}


def main(argv=None) -> int:
    cfg, choice = parse_args(argv)
    try:
        detector = build_detector(choice)
        T, base_frame = None, None
        if cfg.base_from_camera:
            from jaxgrasp.camera_grasps import read_base_from_camera

            T, base_frame = read_base_from_camera(cfg.base_from_camera)
            base_frame = base_frame or "base_link"
        show = window_available(cfg.display) if cfg.out is None else (cfg.display == "yes" and
                                                                       window_available("yes"))
        out = pathlib.Path(cfg.out) if cfg.out else (None if show else pathlib.Path("checkpoints/live"))
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
        from jaxgrasp.capture import next_number, writer_from_args

        capture = writer_from_args(cfg.save, cfg.save_every, cfg.save_interval, default_every=0 if show else 1)
        camera, what = open_camera(cfg)
    except (ValueError, OSError, ImportError, RuntimeError) as exc:
        print(f"live: error: {exc}", file=sys.stderr)
        return 2
    K = camera.intrinsics if cfg.camera == "software" else None
    print(f"ran {detector.source} on {camera.name}" + (f" streaming {what} (fx={K.fx}, fy={K.fy}, cx={K.cx}, "
                                                        f"cy={K.cy}, depth scale {camera.depth_scale} m)" if K else
                                                        f" (depth scale {camera.depth_scale} m)"))
    print(("showing the grasps in a window ('q' or Ctrl-C stops)" if show else "no display: ")
          + (f"{' and ' if show else ''}writing PNGs and grasps.jsonl to {out}" if out is not None else ""))
    if capture is not None:
        print(f"keeping {capture.policy}" + (" ('s' in the window)" if show and not capture.every
                                             and not capture.interval_s else "") + f" in {capture.folder}, "
              f"from pcd{next_number(capture.folder):04d} on")
    try:
        result = run(cfg, detector, camera, show=show, out=out, T=T, base_frame=base_frame, capture=capture)
    except (ValueError, RuntimeError) as exc:
        print(f"live: error: {exc}", file=sys.stderr)
        return 2
    print(f"live: stopped ({result['stopped']}) after {result['frames']} frames, {result['grasps']} grasps, "
          f"{result['fps']:.1f} frames/s (detection {result['detection_ms']:.0f} ms a frame; arrival to grasps "
          f"{result['latency_ms_median']:.0f} ms median, {result['latency_ms_p99']:.0f} ms 99th percentile)")
    print(f"live: {result['summary']}" + (f", {result['read_errors']} failed camera reads"
                                          if result["read_errors"] else ""))
    if capture is not None:
        print(f"live: kept {len(result['saved'])} frames in {capture.folder}; label them with "
              f"python -m train.label {capture.folder}")
    return 1 if result["stopped"] == "camera silent" else 0


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
