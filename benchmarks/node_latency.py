"""The ROS 2 node keeping up: a camera bag replayed in real time through the node's per-frame step and its
drop policy (`jaxgrasp.ros.worker.FrameWorker`, what the node runs), beside a FIFO queue of the same frames.

    python benchmarks/node_latency.py                  # 300 frames at 30 Hz, the shipped RGB model (auto runtime)
    python benchmarks/node_latency.py --quick          # 40 frames, a smoke run

The bag (`write_camera_bag`: depth 16UC1, rgb8, camera info, the real Cornell frames pcd0100/pcd0101 when
../shared is there) is read back, and its messages are offered to the worker at their bag times as a
driver publishes them, one thread; the worker's thread detects. For each processed frame the latency is from
the moment its messages were published (its stamp, moved to now) to the end of its output messages. Printed:
frames processed / dropped, latency median, 99th percentile and max; the FIFO row is the same step with every
frame kept in order (what a subscriber queue without a drop policy does).
"""

from __future__ import annotations

import argparse
import collections
import pathlib
import sys
import tempfile
import threading
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import environment, finish, print_environment, table  # noqa: E402

from jaxgrasp import runtime  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data" / "real" / "cornell" / "01"
MODEL = "cbam-aspp-squeezenet-cornell-rgb"


class Fifo:
    """The LatestFrame interface with nothing dropped: every frame waits its turn."""

    def __init__(self):
        self.queue, self.cond, self.closed = collections.deque(), threading.Condition(), False
        self.received = self.dropped = 0
        self.longest = 0

    def put(self, item):
        with self.cond:
            self.queue.append(item)
            self.received += 1
            self.longest = max(self.longest, len(self.queue))
            self.cond.notify()
        return False

    def take(self, timeout=None):
        from jaxgrasp.stream import Closed

        with self.cond:
            if not self.cond.wait_for(lambda: self.queue or self.closed, timeout):
                return None
            if not self.queue:
                raise Closed()
            return self.queue.popleft()

    def close(self):
        with self.cond:
            self.closed = True
            self.cond.notify_all()


def camera_bag(folder: pathlib.Path, count: int, rate_hz: float):
    """(bag path, where its frames come from): `count` frames at `rate_hz`."""
    import numpy as np

    from jaxgrasp.robot import CameraIntrinsics
    from jaxgrasp.ros.bag import write_camera_bag

    if (SHARED / "pcd0100d.tiff").is_file():
        from jaxgrasp.data.images import read_depth, read_rgb

        pairs = [(read_depth(SHARED / f"{n}d.tiff"), read_rgb(SHARED / f"{n}r.png")) for n in ("pcd0100", "pcd0101")]
        what = "the real Cornell frames pcd0100/pcd0101"
    else:
        from jaxgrasp.data.synthetic import generate_sample

        pairs = [(s.depth, s.rgb) for s in (generate_sample(k, 0) for k in range(2))]
        what = "synthetic scenes (no ../shared)"
    frames = [(np.nan_to_num(d), c) for d, c in (pairs[k % len(pairs)] for k in range(count))]
    K = CameraIntrinsics(612.3, 611.9, 319.5, 239.5, 640, 480)
    return write_camera_bag(folder / "camera", frames, K, period_ns=int(round(1e9 / rate_hz))), what


def replay(detector, bag, policy: str, rate_hz: float) -> dict:
    """Offer the bag's frames to a FrameWorker in real time; its numbers."""
    from jaxgrasp.ros.bag import read_messages
    from jaxgrasp.ros.messages import RosbagsFactory
    from jaxgrasp.ros.pipeline import Topics
    from jaxgrasp.ros.worker import FrameWorker
    from jaxgrasp.stream import percentile_ms

    topics = Topics()
    role = {topics.depth: 0, topics.info: 1, topics.rgb: 2}
    by_stamp: dict = {}
    for topic, t, msg in read_messages(bag):
        by_stamp.setdefault(t, [None] * 3)[role[topic]] = msg
    stamps = sorted(by_stamp)
    offset = [0]  # wall clock - bag clock: the stamps, moved to when they are published
    worker = FrameWorker(detector, RosbagsFactory(), publish=lambda out: None, log=lambda line: None, topics=topics,
                         clock=lambda: time.time_ns() - offset[0], report_every=0)
    if policy == "fifo":
        worker.slot = Fifo()
    stop = threading.Event()
    loop = threading.Thread(target=worker.run, args=(stop,))
    loop.start()
    start = time.time_ns()
    offset[0] = start - stamps[0]
    for t in stamps:
        wait = (t + offset[0] - time.time_ns()) / 1e9
        if wait > 0:
            time.sleep(wait)
        worker.offer(*by_stamp[t])
    published_s = (time.time_ns() - start) / 1e9
    if policy == "fifo":  # let the queue drain
        while worker.guard.processed + worker.guard.skipped < len(stamps):
            time.sleep(0.01)
    else:
        time.sleep(0.5)
    stop.set()
    worker.close()
    loop.join(60)
    lat = worker.guard.latency_ns
    return {"policy": policy, "frames": len(stamps), "rate_hz": rate_hz, "published_s": published_s,
            "processed": worker.guard.processed, "dropped": worker.slot.dropped, "skipped": worker.guard.skipped,
            "latency_median_ms": percentile_ms(lat, 50), "latency_p99_ms": percentile_ms(lat, 99),
            "latency_max_ms": max(lat) / 1e6 if lat else float("nan"),
            "detect_ms": 1000 * worker.busy_s / max(worker.guard.processed, 1),
            "queue_max": getattr(worker.slot, "longest", 1)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="40 frames: a smoke run")
    p.add_argument("--frames", type=int, default=None, help="frames in the bag (default: 300; --quick 40)")
    p.add_argument("--rate", type=float, default=30.0, help="camera rate, Hz (default: %(default)s)")
    p.add_argument("--model", default=MODEL, help="shipped model (default: %(default)s)")
    p.add_argument("--runtime", default="auto", help="what runs it (default: auto, the fastest installed)")
    p.add_argument("--no-fifo", action="store_true", help="skip the FIFO comparison")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/node_latency[-quick].json)")
    a = p.parse_args(argv)
    runtime.configure_cpu(host_devices=1)
    from jaxgrasp.detect import GraspDetector

    count = a.frames or (40 if a.quick else 300)
    env = environment(runtime.allocator_description())
    print_environment(env)
    start = time.perf_counter()
    detector = GraspDetector.pretrained(a.model, runtime=a.runtime)
    with tempfile.TemporaryDirectory(prefix="jaxgrasp-node-") as tmp:
        bag, what = camera_bag(pathlib.Path(tmp), count, a.rate)
        import numpy as np

        warm = np.zeros((480, 640, 3), np.uint8) + 80
        for _ in range(3):
            detector.detect(depth=np.full((480, 640), 0.7, np.float32), rgb=warm)
        rows = [replay(detector, bag, "newest wins", a.rate)]
        if not a.no_fifo:
            rows.append(replay(detector, bag, "fifo", a.rate))
    print(f"\n== {count} frames at {a.rate:g} Hz ({what}) through the node's step: {detector.source} ==")
    print(table(rows, [("policy", "policy", ""), ("frames", "frames", "d"), ("processed", "processed", "d"),
                       ("dropped", "dropped", "d"), ("skipped", "skipped", "d"),
                       ("latency median ms", "latency_median_ms", ".1f"), ("p99 ms", "latency_p99_ms", ".1f"),
                       ("max ms", "latency_max_ms", ".1f"), ("step ms", "detect_ms", ".1f"),
                       ("queue max", "queue_max", "d")]))
    result = {"benchmark": "node_latency", "quick": a.quick, "environment": env, "source": detector.source,
              "frames_from": what, "rows": rows}
    return finish(result, "node_latency", a.out, start)


if __name__ == "__main__":
    main()
