"""Keeping up with a camera that never waits: newest-frame-wins hand-off and per-frame fault handling, shared
by the ROS 2 node (`jaxgrasp.ros.worker`) and the live command (`jaxgrasp.commands.live`).

Why: detection (30-60 ms on a 2-core PC) can be slower than the camera (33 ms at 30 Hz). A queue in between
grows without bound and every grasp is older than the last; dropping all but the newest frame keeps the
latency from a frame's stamp to its grasps at about one detection. And a robot runs all day: one bad frame
(all zeros, a wrong encoding, a stamp from the past, a detector exception) must cost that frame, with one
clear line in the log and a count, never the loop.

    slot = LatestFrame()                      # camera side: slot.put(frame) (replaces, counts the drop)
    guard = FrameGuard(log=print)             # loop side:
    item = slot.take(timeout=2.0)             #   None: no frame for 2 s (a stalled camera; the caller decides)
    result = guard.run(stamp_ns, lambda: detect(item))   # None when the frame was skipped (guard.counts says why)
"""

from __future__ import annotations

import collections
import dataclasses
import re
import threading
import time
from typing import Any, Callable

# Why a frame is skipped (the keys of FrameGuard.counts, in the order a summary prints them)
SKIPS = ("out_of_order", "empty", "bad_message", "no_transform", "detector_error")
SKIP_WORDS = {"out_of_order": "stamped out of order", "empty": "of zeros or NaNs", "bad_message": "bad messages",
              "no_transform": "without a transform", "detector_error": "detector errors"}


class Closed(Exception):
    """The slot was closed: the producer has stopped."""


class LatestFrame:
    """A one-frame mailbox between a producer thread (camera, subscriber) and the detection loop: `put`
    replaces an unread frame (counted in `dropped`), `take` waits for one; memory stays one frame."""

    def __init__(self):
        self._cond = threading.Condition()
        self._item: Any = None
        self._full = False
        self._closed = False
        self.received = 0
        self.dropped = 0

    def put(self, item) -> bool:
        """Offer the newest frame; True when it replaced one the loop had not taken (that one is dropped)."""
        with self._cond:
            replaced = self._full
            self.received += 1
            self.dropped += replaced
            self._item, self._full = item, True
            self._cond.notify()
            return replaced

    def take(self, timeout: float | None = None):
        """The newest frame, waiting at most `timeout` seconds (None: forever); None when none came in time.
        Raises Closed once the slot is closed and empty."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._full or self._closed, timeout):
                return None
            if not self._full:
                raise Closed()
            item, self._item, self._full = self._item, None, False
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class NoTransform(Exception):
    """The frame's pose in the base frame is unknown at its stamp (TF2 lookup failed)."""


class EmptyFrame(ValueError):
    """A frame whose image holds no data (all zeros or NaNs): a camera starting up or a cable fault."""


def check_not_empty(depth=None, rgb=None, where: str = "frame") -> None:
    """Raise EmptyFrame when the depth has no valid pixel (all NaN/0/negative) or the colour image is all zero."""
    import numpy as np

    if depth is not None:
        d = np.asarray(depth)
        valid = np.isfinite(d) & (d > 0) if d.dtype.kind == "f" else d > 0
        if not valid.any():
            raise EmptyFrame(f"{where}: the depth image {d.shape[1]}x{d.shape[0]} is all zeros or NaNs")
    if rgb is not None and not np.asarray(rgb).any():
        raise EmptyFrame(f"{where}: the colour image is all zeros")


@dataclasses.dataclass
class FrameGuard:
    """Runs one frame's work and turns each fault into a skip: one log line (each fault the first time, the
    same fault again at most every `quiet_s` seconds), a count in `counts`, and the loop goes on.

    Out of order: a stamp not newer than the last processed one (a bag replayed twice, a driver restart, two
    publishers on one topic) is skipped, as its grasps would be older than those already published. `latency_ns`
    keeps, per processed frame, the time from its stamp (`clock`, the stamps' clock) to the end of its work."""

    log: Callable[[str], Any] = print
    clock: Callable[[], int] = time.time_ns
    quiet_s: float = 5.0
    counts: collections.Counter = dataclasses.field(default_factory=collections.Counter)
    latency_ns: list = dataclasses.field(default_factory=list)
    last_stamp: int | None = None
    processed: int = 0
    _said: dict = dataclasses.field(default_factory=dict)

    def skip(self, kind: str, message: str) -> None:
        self.counts[kind] += 1
        now = time.monotonic()
        key = (kind, re.sub(r"\d[\d.]*", "#", message))  # one fault, whatever its stamps and counts
        if key not in self._said or now - self._said[key] >= self.quiet_s:
            self._said[key] = now
            n = self.counts[kind]
            self.log(f"skipped a frame ({kind.replace('_', ' ')}, {n} so far): {message}")

    def run(self, stamp_ns: int | None, work: Callable[[], Any], since_ns: int | None = None):
        """work()'s result, or None when the frame was skipped (see the class docstring). `since_ns`: what the
        latency is counted from when the stamps are on another clock (a camera's own), e.g. its arrival."""
        if stamp_ns is not None and self.last_stamp is not None and stamp_ns <= self.last_stamp:
            self.skip("out_of_order", f"stamp {stamp_ns} ns is not after the last processed frame's "
                                      f"{self.last_stamp} ns ({(self.last_stamp - stamp_ns) / 1e6:.1f} ms earlier)")
            return None
        try:
            result = work()
        except EmptyFrame as exc:
            self.skip("empty", str(exc))
            return None
        except NoTransform as exc:
            self.skip("no_transform", str(exc))
            return None
        except ValueError as exc:  # RosMessageError, FrameError: the text names the topic or file and the fault
            kind = "empty" if "no valid pixel" in str(exc) else "bad_message"
            self.skip(kind, str(exc))
            return None
        except Exception as exc:  # noqa: BLE001 - a detector fault on one frame must not end the loop
            self.skip("detector_error", f"{type(exc).__name__}: {exc}")
            return None
        self.processed += 1
        if stamp_ns is not None:
            self.last_stamp = stamp_ns
        if since_ns is not None or stamp_ns is not None:
            self.latency_ns.append(self.clock() - (stamp_ns if since_ns is None else since_ns))
        return result

    @property
    def skipped(self) -> int:
        return sum(self.counts[k] for k in SKIPS)

    def summary(self, dropped: int = 0) -> str:
        """'N processed, M dropped (newest wins), K skipped: ...' for the end of a run."""
        parts = [f"{self.counts[k]} {SKIP_WORDS[k]}" for k in SKIPS if self.counts[k]]
        return (f"{self.processed} processed, {dropped} dropped (newest wins), {self.skipped} skipped"
                + (f": {', '.join(parts)}" if parts else ""))


class CameraReader:
    """A thread that reads a camera (`read()`, blocking) as fast as it delivers and offers each frame, with
    its arrival time (`clock`), to a LatestFrame: the detection loop takes the newest and the rest are dropped.
    A read that raises (librealsense's "Frame didn't arrive within 5000") is one log line per distinct error
    and a retry; the loop's own timeout decides when a silent camera ends the run."""

    def __init__(self, read: Callable[[], Any], slot: LatestFrame, log: Callable[[str], Any] = print,
                 clock: Callable[[], int] = time.monotonic_ns, retry_s: float = 0.05):
        self.read, self.slot, self.log, self.clock, self.retry_s = read, slot, log, clock, retry_s
        self.errors = 0
        self._stop = threading.Event()
        self._said: set = set()
        self.thread = threading.Thread(target=self._loop, name="camera-reader", daemon=True)

    def start(self) -> "CameraReader":
        self.thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.read()
            except Exception as exc:  # noqa: BLE001 - a camera fault: say it once, keep trying
                self.errors += 1
                text = f"{type(exc).__name__}: {exc}"
                if text not in self._said:
                    self._said.add(text)
                    self.log(f"camera read failed ({self.errors} so far), retrying: {text}")
                self._stop.wait(self.retry_s)
                continue
            self.slot.put((self.clock(), frame))

    def stop(self, timeout: float = 10.0) -> None:
        """Stop reading (waits for a read in progress, up to `timeout` s), before the camera itself stops."""
        self._stop.set()
        if self.thread.is_alive():
            self.thread.join(timeout)


def percentile_ms(values_ns, q: float) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(values_ns, dtype=np.float64), q) / 1e6) if len(values_ns) else float("nan")
