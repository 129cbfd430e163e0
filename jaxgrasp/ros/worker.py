"""The ROS 2 node's per-frame work behind its drop policy, without ROS: subscriber callbacks `offer` synced
messages, one thread `run`s the loop (newest frame wins, `jaxgrasp.stream`), so the node never queues frames
and a fault costs one frame (tests and benchmarks/node_latency.py drive it with messages from bags).

    worker = FrameWorker(detector, factory, publish=publish, log=logger.info, frame_timeout=2.0, on_timeout="exit")
    subscriber callback: worker.offer(depth_msg, info_msg, rgb_msg); worker.saw_depth() on every depth image
    worker thread:       reason = worker.run(stop_event)   # "stopped", or "timeout" (camera silent, on_timeout=exit)

A camera that stops sending: after `frame_timeout` seconds without a frame, one line says what is missing (no
depth images at all, or depth images without a camera info / colour image within the sync slop), then the
worker waits (on_timeout='wait', a line again every frame_timeout) or returns 'timeout' (on_timeout='exit').
"""

from __future__ import annotations

import time
from typing import Any, Callable

from jaxgrasp.ros.pipeline import GraspSettings, Topics, frame_from_messages, grasp_messages
from jaxgrasp.stream import Closed, FrameGuard, LatestFrame, NoTransform, check_not_empty

ON_TIMEOUT = ("wait", "exit")


class FrameWorker:
    def __init__(self, detector, factory, *, publish: Callable[[Any], None], log: Callable[[str], Any] = print,
                 topics: Topics = Topics(), settings: GraspSettings = GraspSettings(),
                 base_from_camera: Callable[[Any], Any] = lambda depth_msg: None, frame_timeout: float = 0.0,
                 on_timeout: str = "wait", clock: Callable[[], int] = time.time_ns, report_every: int = 30):
        if on_timeout not in ON_TIMEOUT:
            raise ValueError(f"on_timeout must be one of {ON_TIMEOUT}, got {on_timeout!r}")
        if frame_timeout < 0:
            raise ValueError(f"frame_timeout must be >= 0 seconds (0: wait forever), got {frame_timeout}")
        self.detector, self.factory, self.publish, self.log = detector, factory, publish, log
        self.topics, self.settings, self.base_from_camera = topics, settings, base_from_camera
        self.frame_timeout, self.on_timeout, self.report_every = float(frame_timeout), on_timeout, report_every
        self.slot = LatestFrame()
        self.guard = FrameGuard(log=log, clock=clock)
        self.timeouts = 0
        self.depth_seen = 0  # depth images that arrived alone (saw_depth), synced or not
        self.busy_s = 0.0
        self._started = time.monotonic()

    # -- subscriber side ------------------------------------------------------------------------------------
    def offer(self, depth_msg, info_msg, rgb_msg=None) -> None:
        """A synced frame from the subscribers: replaces any frame the loop has not taken yet."""
        self.slot.put((depth_msg, info_msg, rgb_msg))

    def saw_depth(self, *_msg) -> None:
        """Every depth image, synced or not: tells a camera that stopped from a camera info that never came."""
        self.depth_seen += 1

    def close(self) -> None:
        self.slot.close()

    # -- the loop -------------------------------------------------------------------------------------------
    def frame(self, depth_msg, info_msg, rgb_msg=None):
        """One frame's output (pipeline.FrameOutput), raising on a fault (FrameGuard turns that into a skip)."""
        from jaxgrasp.camera_grasps import locate_grasps
        from jaxgrasp.ros.messages import describe
        from jaxgrasp.ros.pipeline import FrameOutput

        frame = frame_from_messages(depth_msg, info_msg, rgb_msg, topics=self.topics)
        check_not_empty(frame.depth, frame.rgb, where=describe(self.topics.depth, depth_msg))
        try:
            T = self.base_from_camera(depth_msg)
        except Exception as exc:  # tf2 lookup, extrapolation, connectivity errors
            raise NoTransform(f"no transform {self.settings.base_frame} <- {depth_msg.header.frame_id}: {exc}") from exc
        located = locate_grasps(self.detector, frame, T_base_camera=T,
                                base_frame=self.settings.base_frame if T is not None else None,
                                max_grasps=self.settings.max_grasps)
        pose, poses, markers = grasp_messages(self.factory, located, frame.stamp_ns, self.settings)
        return FrameOutput(located=located, frame=frame, pose=pose, poses=poses, markers=markers)

    def step(self, timeout: float | None) -> str:
        """Take the newest frame (waiting at most `timeout` s) and process it: 'frame', 'skipped', 'idle' (none
        came) or 'closed'."""
        from jaxgrasp.ros.messages import stamp_ns

        try:
            item = self.slot.take(timeout)
        except Closed:
            return "closed"
        if item is None:
            return "idle"
        try:
            stamp = stamp_ns(item[0])
        except Exception:  # noqa: BLE001 - a header without a stamp: the guard reports the message itself
            stamp = None
        start = time.perf_counter()
        out = self.guard.run(stamp, lambda: self.frame(*item))
        self.busy_s += time.perf_counter() - start
        if out is None:
            return "skipped"
        self.publish(out)
        n = self.guard.processed
        if self.report_every and n % self.report_every == 1:
            best = out.located.poses[0] if out.located.poses else None
            wall = time.monotonic() - self._started
            self.log(f"{n} frames, {n / max(wall, 1e-9):.1f} frames/s ({1000 * self.busy_s / n:.0f} ms each), "
                     f"{self.slot.dropped} dropped; best: "
                     + (f"{best.position.round(3).tolist()} m, quality {best.quality:.2f}" if best else "none"))
        return "frame"

    def silent_line(self, seconds: float, depth_before: int) -> str:
        info = f"{self.topics.info}" + (f" and {self.topics.rgb}" if self.topics.rgb else "")
        if self.depth_seen > depth_before:
            return (f"no synced frame for {seconds:.1f} s: depth images arrive on {self.topics.depth} but no camera "
                    f"info / colour image on {info} within the sync slop")
        return f"no frame for {seconds:.1f} s: nothing arrives on {self.topics.depth} (camera stopped?)"

    def run(self, stop=None, poll: float = 0.2) -> str:
        """The loop until `stop` (a threading.Event) is set or the slot is closed ('stopped'), or until the
        camera is silent for frame_timeout seconds with on_timeout='exit' ('timeout')."""
        last, depth_before = time.monotonic(), self.depth_seen
        while stop is None or not stop.is_set():
            result = self.step(poll)
            now = time.monotonic()
            if result == "closed":
                break
            if result != "idle":
                last, depth_before = now, self.depth_seen
                continue
            if self.frame_timeout and now - last >= self.frame_timeout:
                self.timeouts += 1
                line = self.silent_line(now - last, depth_before)
                if self.on_timeout == "exit":
                    self.log(line + "; stopping (on_timeout: exit)")
                    return "timeout"
                self.log(line + "; waiting (on_timeout: wait)")
                last, depth_before = now, self.depth_seen
        return "stopped"

    def summary(self) -> str:
        return self.guard.summary(self.slot.dropped) + (f", {self.timeouts} timeouts" if self.timeouts else "")
