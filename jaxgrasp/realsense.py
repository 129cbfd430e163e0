"""Intel RealSense frames as `jaxgrasp.camera_grasps.CameraFrame`s: a live camera through librealsense's
pipeline, or frames injected into librealsense's software device (a camera-free test of the same path).

    with RealSenseCamera(serial=None) as camera:          # the first camera found, or the one of a serial
        frame = camera.read()                             # depth aligned to colour, in the colour intrinsics
    with SoftwareCamera([(depth_m, rgb)], intrinsics, depth_scale=0.00025) as camera:
        frame = camera.read()

Both hand librealsense framesets to `frame_from_frameset`: `rs.align(rs.stream.color)` registers the depth to
the colour image, the intrinsics are the colour stream's own (`video_stream_profile.get_intrinsics()`:
your unit's calibration, not typical D435 values), and the depth scale is the one the depth frame carries
(`depth_frame.get_units()`, the device's depth units option: 0.001 on a D435, 0.00025 on an L515 or D405).
The frame keeps the raw z16 depth with that scale, so detection converts exactly as the sensor defines.

pyrealsense2 (`pip install 'jaxgrasp[realsense]'`; it needs libusb-1.0, e.g. `apt-get install libusb-1.0-0`)
is imported when a camera is opened, not with this module.
"""

from __future__ import annotations

import time

import numpy as np

from jaxgrasp.camera_grasps import CameraFrame
from jaxgrasp.robot.camera import CameraIntrinsics

FRAME_ID = "camera_color_optical_frame"  # realsense-ros's name for the colour optical frame


def import_pyrealsense2():
    """pyrealsense2, or an ImportError that says how to install it (and the exact reason it failed)."""
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise ImportError(f"RealSense cameras need pyrealsense2 ({exc}): pip install 'jaxgrasp[realsense]'"
                          + ("; librealsense also needs libusb-1.0 (Debian/Ubuntu: apt-get install libusb-1.0-0)"
                             if "libusb" in str(exc) else "")) from None
    return rs


def intrinsics_of(rs_intrinsics) -> CameraIntrinsics:
    """`CameraIntrinsics` of an rs.intrinsics (fx, fy, ppx, ppy, width, height)."""
    i = rs_intrinsics
    return CameraIntrinsics(float(i.fx), float(i.fy), float(i.ppx), float(i.ppy), int(i.width), int(i.height))


def frame_from_frameset(frameset, align, frame_id: str = FRAME_ID) -> CameraFrame | None:
    """The CameraFrame of a librealsense frameset: depth aligned to colour, the colour stream's intrinsics,
    the depth frame's units; None when the frameset lacks depth or colour."""
    rs = import_pyrealsense2()
    if not (frameset.first_or_default(rs.stream.depth) and frameset.first_or_default(rs.stream.color)):
        return None
    aligned = align.process(frameset)
    depth, colour = aligned.get_depth_frame(), aligned.get_color_frame()
    if not depth or not colour:
        return None
    intrinsics = intrinsics_of(colour.profile.as_video_stream_profile().get_intrinsics())
    rgb = np.asanyarray(colour.get_data()).copy()
    fmt = colour.profile.format()
    if fmt == rs.format.bgr8:
        rgb = np.ascontiguousarray(rgb[:, :, ::-1])
    elif fmt != rs.format.rgb8:
        raise ValueError(f"colour stream format {fmt}: expected rgb8 or bgr8")
    return CameraFrame(depth=np.asanyarray(depth.get_data()).copy(), depth_scale=float(depth.get_units()), rgb=rgb,
                       intrinsics=intrinsics, stamp_ns=int(round(frameset.get_timestamp() * 1e6)),
                       frame_id=frame_id)


class RealSenseCamera:
    """A RealSense camera through rs.pipeline: depth (z16) and colour (rgb8) at width x height and fps."""

    def __init__(self, serial: str | None = None, width: int = 640, height: int = 480, fps: int = 30):
        self.serial, self.width, self.height, self.fps = serial, int(width), int(height), int(fps)
        self.pipeline = None

    def start(self) -> "RealSenseCamera":
        rs = import_pyrealsense2()
        devices = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not devices:
            raise RuntimeError("no RealSense camera found (is it plugged into a USB 3 port? rs-enumerate-devices "
                               "lists what librealsense sees)")
        if self.serial is not None and self.serial not in devices:
            raise RuntimeError(f"no RealSense camera with serial {self.serial}; connected: {', '.join(devices)}")
        config = rs.config()
        if self.serial is not None:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        self.pipeline = rs.pipeline()
        profile = self.pipeline.start(config)
        device = profile.get_device()
        self.depth_scale = float(device.first_depth_sensor().get_depth_scale())
        self.name = f"{device.get_info(rs.camera_info.name)} {device.get_info(rs.camera_info.serial_number)}"
        self.align = rs.align(rs.stream.color)
        return self

    def read(self, timeout_ms: int = 5000) -> CameraFrame:
        while True:
            frame = frame_from_frameset(self.pipeline.wait_for_frames(timeout_ms), self.align)
            if frame is not None:
                return frame

    def stop(self) -> None:
        if self.pipeline is not None:
            self.pipeline.stop()
            self.pipeline = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


class SoftwareCamera:
    """librealsense's software device: a depth sensor (z16, depth units `depth_scale` m) and a colour
    sensor (rgb8), both with `intrinsics` and identity extrinsics, whose frames are the given (depth in
    metres, rgb) pairs, injected in turn (and again from the start) and read back through rs.syncer and
    rs.align like a camera's."""

    def __init__(self, frames, intrinsics: CameraIntrinsics, depth_scale: float = 0.00025, fps: int = 30,
                 serial: str = "jaxgrasp-software"):
        self.frames = [(np.asarray(d), np.asarray(c, dtype=np.uint8)) for d, c in frames]
        if not self.frames:
            raise ValueError("SoftwareCamera needs at least one (depth, rgb) frame")
        h, w = self.frames[0][0].shape[:2]
        for d, c in self.frames:
            if d.shape[:2] != (h, w) or c.shape != (h, w, 3):
                raise ValueError(f"software camera frames must all be depth (H, W) and rgb (H, W, 3) of one size, "
                                 f"got {d.shape} and {c.shape} (first {h}x{w})")
        self.intrinsics = CameraIntrinsics(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, w, h)
        self.depth_scale, self.fps, self.serial = float(depth_scale), int(fps), serial
        self.name = f"librealsense software device {serial}"
        self.count = 0  # frames injected (librealsense frame numbers)
        self.index = 0  # frames handed out
        self.device = None

    def _units(self, depth_m) -> np.ndarray:
        d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0) / self.depth_scale
        return np.where((d > 0) & (d < 65535.5), np.round(d), 0).astype(np.uint16)

    def start(self) -> "SoftwareCamera":
        rs = import_pyrealsense2()
        K = self.intrinsics
        dev = rs.software_device()
        dev.register_info(rs.camera_info.name, "jaxgrasp software camera")
        dev.register_info(rs.camera_info.serial_number, self.serial)

        def stream(kind, uid, bpp, fmt):
            i = rs.intrinsics()
            i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = K.width, K.height, K.fx, K.fy, K.cx, K.cy
            i.model, i.coeffs = rs.distortion.none, [0.0] * 5
            v = rs.video_stream()
            v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = (kind, 0, uid, K.width, K.height,
                                                                             self.fps, bpp, fmt)
            v.intrinsics = i
            return v

        self.depth_sensor, self.colour_sensor = dev.add_sensor("Depth"), dev.add_sensor("Color")
        self.depth_profile = self.depth_sensor.add_video_stream(stream(rs.stream.depth, 0, 2, rs.format.z16))
        self.colour_profile = self.colour_sensor.add_video_stream(stream(rs.stream.color, 1, 3, rs.format.rgb8))
        self.depth_sensor.add_read_only_option(rs.option.depth_units, self.depth_scale)
        identity = rs.extrinsics()
        identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.colour_profile, identity)
        dev.create_matcher(rs.matchers.dlr_c)
        self.syncer = rs.syncer()
        self.depth_sensor.open(self.depth_profile)
        self.colour_sensor.open(self.colour_profile)
        self.depth_sensor.start(self.syncer)
        self.colour_sensor.start(self.syncer)
        self.align = rs.align(rs.stream.color)
        self.device = dev
        self._units_cache = [self._units(d) for d, _ in self.frames]
        return self

    def _inject(self, k: int) -> None:
        rs = import_pyrealsense2()
        self.count += 1
        for sensor, profile, pixels, bpp in ((self.depth_sensor, self.depth_profile, self._units_cache[k], 2),
                                             (self.colour_sensor, self.colour_profile, self.frames[k][1], 3)):
            f = rs.software_video_frame()
            f.pixels = np.ascontiguousarray(pixels)
            f.bpp, f.stride = bpp, self.intrinsics.width * bpp
            f.timestamp = self.count * 1000.0 / self.fps  # ms
            f.domain = rs.timestamp_domain.hardware_clock
            f.frame_number = self.count
            f.profile = profile.as_video_stream_profile()
            if bpp == 2:
                f.depth_units = self.depth_scale
            sensor.on_video_frame(f)

    def read(self, timeout_ms: int = 2000, tries: int = 4) -> CameraFrame:
        """The next frame (frames[0], frames[1], ... and round again), at most `fps` a second as a camera
        delivers them; the syncer may hand out a lone colour frame first, so this injects the frame again
        until a frameset holds both streams."""
        now = time.monotonic()
        self._due = max(getattr(self, "_due", now), now - 1.0 / self.fps)  # no burst after a pause
        if self._due > now:
            time.sleep(self._due - now)
        self._due += 1.0 / self.fps
        k = self.index % len(self.frames)
        for _ in range(tries):
            self._inject(k)
            frame = frame_from_frameset(self.syncer.wait_for_frames(timeout_ms), self.align)
            if frame is not None:
                self.index += 1
                return frame
        raise RuntimeError(f"the software device gave no depth + colour frameset in {tries} tries")

    def stop(self) -> None:
        if self.device is not None:
            for s in (self.depth_sensor, self.colour_sensor):
                s.stop()
                s.close()
            self.device = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
