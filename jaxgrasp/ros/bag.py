"""ROS 2 bags (MCAP and sqlite3) through `rosbags`: the camera topics of a bag in, the grasps out.

    summary = detect_in_bag("camera_bag", "grasps_bag", detector, Topics(...), GraspSettings(), T_base_camera=T)
    print(summary.line())

Pairing: every depth image is paired, by header stamp, with the nearest colour image within
`sync_tolerance_s` (a depth image without one is skipped and counted, unless the network is depth-only and
the bag has no colour topic) and with the nearest camera info of its topic (intrinsics rarely change; a
bag without any on that topic is an error). Each pair runs through `jaxgrasp.ros.pipeline.process_messages`,
the node's own per-frame step, and its PoseStamped (best grasp), PoseArray and MarkerArray are written with
the depth image's header stamp, at the bag time of the last of the messages it was made from (when a live
node would have published them). By default every input topic is copied too, so that the output bag alone
replays in RViz or Foxglove; `copy_inputs=False` writes the grasp topics only.

`write_camera_bag` writes frames (depth in metres, RGB) with their camera info as a camera driver would,
for demos and tests.
"""

from __future__ import annotations

import bisect
import dataclasses
import os
import pathlib
import time
from typing import Callable, Sequence

import numpy as np

from jaxgrasp.ros.messages import (
    RosbagsFactory,
    RosMessageError,
    depth_to_image,
    intrinsics_to_camera_info,
    rgb_to_image,
    stamp_ns,
)
from jaxgrasp.ros.pipeline import OUTPUT_TOPICS, OUTPUT_TYPES, FrameOutput, GraspSettings, Topics, process_messages

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STORAGES = ("mcap", "sqlite3")
WRITER_VERSION = 8  # the oldest rosbag2 metadata version rosbags writes


class BagError(ValueError):
    """A bag that cannot be read as asked (missing topic, wrong type, nothing to pair)."""


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.rosbag2 import StoragePlugin, Writer
    except ImportError:
        raise ImportError("ROS bags need the rosbags package: pip install 'jaxgrasp[ros]'") from None
    return AnyReader, Writer, StoragePlugin


def bag_storage(path) -> str:
    """'mcap' or 'sqlite3': the storage of a rosbag2 directory (or a bare .mcap / .db3 file)."""
    path = pathlib.Path(path)
    files = [path] if path.is_file() else sorted(path.glob("*"))
    if any(f.suffix == ".mcap" for f in files):
        return "mcap"
    if any(f.suffix == ".db3" for f in files):
        return "sqlite3"
    raise BagError(f"{path}: neither an MCAP nor a sqlite3 ROS 2 bag (no .mcap or .db3 file)")


def open_writer(path, storage: str = "mcap", overwrite: bool = False):
    """A rosbags Writer for a new bag directory at `path` (an existing one only with overwrite)."""
    _, Writer, StoragePlugin = _rosbags()
    if storage not in STORAGES:
        raise BagError(f"storage must be one of {STORAGES}, got {storage!r}")
    path = pathlib.Path(path)
    if path.exists():
        if not overwrite:
            raise FileExistsError(f"{path}: exists; choose another --out or pass --overwrite")
        import shutil

        shutil.rmtree(path) if path.is_dir() else path.unlink()
    path.parent.mkdir(parents=True, exist_ok=True)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    return Writer(path, version=WRITER_VERSION, storage_plugin=plugin)


# ------------------------------------------------------------------------------------- camera bags


def write_camera_bag(path, frames: Sequence[tuple], intrinsics, *, topics: Topics = Topics(),
                     depth_encoding: str = "16UC1", rgb_encoding: str = "rgb8",
                     frame_id: str = "camera_color_optical_frame", start_ns: int = 1_700_000_000_000_000_000,
                     period_ns: int = 100_000_000, rgb_offset_ns: int = 0, storage: str = "mcap",
                     overwrite: bool = False) -> pathlib.Path:
    """A ROS 2 bag of camera frames: per (depth_m, rgb) pair (rgb may be None) a depth Image, a colour
    Image stamped rgb_offset_ns later and a CameraInfo, frame k stamped start_ns + k period_ns (bag time =
    stamp). Returns the bag directory."""
    factory = RosbagsFactory()
    ts = factory.typestore
    with open_writer(path, storage, overwrite) as writer:
        depth_c = writer.add_connection(topics.depth, IMAGE, typestore=ts)
        info_c = writer.add_connection(topics.info, CAMERA_INFO, typestore=ts)
        rgb_c = writer.add_connection(topics.rgb, IMAGE, typestore=ts) if topics.rgb else None
        for k, (depth, rgb) in enumerate(frames):
            t = int(start_ns) + k * int(period_ns)
            h, w = np.asarray(depth).shape[:2]
            writer.write(depth_c, t, ts.serialize_cdr(depth_to_image(factory, depth, t, frame_id, depth_encoding),
                                                      IMAGE))
            writer.write(info_c, t, ts.serialize_cdr(intrinsics_to_camera_info(factory, intrinsics, t, frame_id, w, h),
                                                     CAMERA_INFO))
            if rgb is not None and rgb_c is not None:
                tr = t + int(rgb_offset_ns)
                writer.write(rgb_c, tr, ts.serialize_cdr(rgb_to_image(factory, rgb, tr, frame_id, rgb_encoding), IMAGE))
    return pathlib.Path(path)


def read_messages(path, topics: Sequence[str] | None = None):
    """[(topic, bag time ns, message)] of a bag, in bag order (all topics, or those named)."""
    AnyReader, _, _ = _rosbags()
    from rosbags.typesys import Stores, get_typestore

    out = []
    with AnyReader([pathlib.Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            out.append((conn.topic, t, reader.deserialize(raw, conn.msgtype)))
    return out


# -------------------------------------------------------------------------------------- detection


@dataclasses.dataclass(frozen=True)
class BagSummary:
    bag: str
    out: str
    frames: int  # depth images detected on
    grasps: int  # grasps published (all frames)
    without_grasp: int  # frames that gave none
    skipped: int  # depth images with no colour image within the tolerance
    seconds: float  # conversion + detection + message building, all frames
    frame_id: str
    topics: dict

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    def line(self) -> str:
        skipped = (f", {self.skipped} depth images skipped (no colour image within the tolerance)"
                   if self.skipped else "")
        return (f"ros_bag: {self.frames} frames, {self.grasps} grasps ({self.without_grasp} frames without one"
                f"{skipped}), {self.fps:.1f} frames/s (messages in to messages out); wrote {self.out}: "
                f"{', '.join(self.topics.values())} in frame {self.frame_id!r}")


def _nearest(stamps: list[int], t: int) -> int | None:
    """Index of the stamp nearest t in a sorted list (the earlier one on a tie)."""
    if not stamps:
        return None
    i = bisect.bisect_left(stamps, t)
    cands = [j for j in (i - 1, i) if 0 <= j < len(stamps)]
    return min(cands, key=lambda j: (abs(stamps[j] - t), j))


def _check_topics(reader, topics: Topics, needs_rgb: bool) -> dict:
    have = {c.topic: c.msgtype for c in reader.connections}
    listing = ", ".join(f"{t} ({m.rsplit('/', 1)[-1]})" for t, m in sorted(have.items())
                        if m in (IMAGE, CAMERA_INFO)) or "none"
    wanted = {"depth": (topics.depth, IMAGE, "--depth-topic"), "info": (topics.info, CAMERA_INFO, "--info-topic")}
    if topics.rgb and (needs_rgb or topics.rgb in have):
        wanted["rgb"] = (topics.rgb, IMAGE, "--rgb-topic")
    elif needs_rgb:
        raise BagError("the network takes colour but no colour topic was given (--rgb-topic)")
    flags = {"depth": "--depth-topic", "rgb": "--rgb-topic", "info": "--info-topic"}
    roles = list(wanted)
    for i, a in enumerate(roles):
        for b in roles[i + 1:]:
            if wanted[a][0] == wanted[b][0]:
                raise BagError(f"{flags[a]} and {flags[b]} name one topic, {wanted[a][0]}")
    for role, (topic, msgtype, flag) in wanted.items():
        if topic not in have:
            what = "missing camera info: " if role == "info" else ""
            raise BagError(f"{what}the bag has no topic {topic} ({flag}); its image and camera info topics: {listing}")
        if have[topic] != msgtype:
            raise BagError(f"{topic} ({flag}) carries {have[topic]}, expected {msgtype}")
    return {role: topic for role, (topic, _, _) in wanted.items()}


def detect_in_bag(bag, out, detector, topics: Topics = Topics(), settings: GraspSettings = GraspSettings(), *,
                  T_base_camera=None, storage: str | None = None, copy_inputs: bool = True,
                  sync_tolerance_s: float = 0.02, overwrite: bool = False,
                  on_frame: Callable[[int, FrameOutput], None] | None = None) -> BagSummary:
    """Detect grasps on every paired frame of `bag` and write them (and, by default, the input) to the bag
    `out` (see the module docstring). `on_frame(k, output)` sees each frame's result (e.g. to draw it)."""
    AnyReader, _, _ = _rosbags()
    from rosbags.typesys import Stores, get_typestore

    bag = pathlib.Path(bag)
    if not bag.exists():
        raise FileNotFoundError(f"{bag}: no such bag (a rosbag2 directory, or a .mcap / .db3 file)")
    storage = storage or bag_storage(bag)
    needs_rgb = "rgb" in detector.spec.channels
    factory = RosbagsFactory()
    tolerance = int(round(sync_tolerance_s * 1e9))
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        if not reader.is2:
            raise BagError(f"{bag}: a ROS 1 bag; convert it first: rosbags-convert --src {bag} --dst DIR")
        roles = _check_topics(reader, topics, needs_rgb)
        by_topic = {topic: role for role, topic in roles.items()}
        conns = [c for c in reader.connections if c.topic in by_topic]
        # pass 1: header stamps of the camera topics, in bag order
        stamps = {role: [] for role in roles}
        for conn, _, raw in reader.messages(connections=conns):
            stamps[by_topic[conn.topic]].append(stamp_ns(reader.deserialize(raw, conn.msgtype)))
        if not stamps["depth"]:
            raise BagError(f"{topics.depth}: no depth image in {bag}")
        if not stamps["info"]:
            raise BagError(f"missing camera info: {topics.info} has no message in {bag}")
        order = {role: sorted(range(len(s)), key=lambda i: (s[i], i)) for role, s in stamps.items()}
        sorted_stamps = {role: [stamps[role][i] for i in order[role]] for role in roles}

        def match(role, t, limit=None):
            j = _nearest(sorted_stamps[role], t)
            if j is None or (limit is not None and abs(sorted_stamps[role][j] - t) > limit):
                return None
            return order[role][j]

        plan, skipped = {}, 0  # depth index -> {"info": i, "rgb": j or None}
        for d, t in enumerate(stamps["depth"]):
            partners = {"info": match("info", t)}
            if "rgb" in roles:
                partners["rgb"] = match("rgb", t, tolerance)
                if partners["rgb"] is None and needs_rgb:
                    skipped += 1
                    continue
            plan[d] = partners
        if not plan:
            raise BagError(f"no depth image of {topics.depth} has a colour image on {topics.rgb} within "
                           f"{sync_tolerance_s * 1000:.0f} ms (--sync-tolerance)")
        needed = {role: {} for role in roles}  # role -> index -> depth indices that use it
        for d, partners in plan.items():
            needed["depth"][d] = [d]
            for role, i in partners.items():
                if i is not None:
                    needed[role].setdefault(i, []).append(d)

        # pass 2: copy, collect the partners of each planned depth image, detect as soon as all are in
        held = {role: {} for role in roles}  # role -> index -> message
        arrived = {d: 0 for d in plan}
        count = {role: 0 for role in roles}
        frames = grasps = without = 0
        seconds = 0.0
        frame_id = None
        writer = open_writer(out, storage, overwrite)
        try:
            writer.open()
            copies = {}
            if copy_inputs:
                for c in reader.connections:
                    ext = c.ext
                    copies[c.id] = writer.add_connection(
                        c.topic, c.msgtype, typestore=reader.typestore,
                        serialization_format=getattr(ext, "serialization_format", "cdr"),
                        offered_qos_profiles=getattr(ext, "offered_qos_profiles", ()))
            outs = {k: writer.add_connection(OUTPUT_TOPICS[k], OUTPUT_TYPES[k], typestore=factory.typestore)
                    for k in OUTPUT_TOPICS}
            all_conns = reader.connections if copy_inputs else conns
            for conn, t, raw in reader.messages(connections=all_conns):
                if conn.id in copies:
                    writer.write(copies[conn.id], t, raw)
                role = by_topic.get(conn.topic)
                if role is None:
                    continue
                i = count[role]
                count[role] += 1
                if i not in needed[role]:
                    continue
                held[role][i] = reader.deserialize(raw, conn.msgtype)
                for d in list(needed[role][i]):
                    arrived[d] += 1
                    if arrived[d] < 1 + sum(v is not None for v in plan[d].values()):
                        continue
                    start = time.perf_counter()
                    result = process_messages(
                        detector, factory, held["depth"][d], held["info"][plan[d]["info"]],
                        held["rgb"][plan[d]["rgb"]] if plan[d].get("rgb") is not None else None,
                        topics=topics, settings=settings, T_base_camera=T_base_camera)
                    seconds += time.perf_counter() - start
                    for name in ("pose", "poses", "markers"):
                        msg = getattr(result, name)
                        if msg is not None:  # no PoseStamped for a frame without a grasp
                            writer.write(outs[name], t, factory.typestore.serialize_cdr(msg, OUTPUT_TYPES[name]))
                    n = len(result.located.poses)
                    grasps += n
                    without += n == 0
                    frame_id = result.located.frame_id
                    if on_frame is not None:
                        on_frame(frames, result)
                    frames += 1
                    _release(held, needed, plan, d)
            writer.close()
        except BaseException:
            try:
                writer.close()
            except Exception:  # noqa: BLE001 - the first error is the one to report
                pass
            _remove(out)  # no half-written bag that looks complete
            raise
    return BagSummary(bag=os.fspath(bag), out=os.fspath(out), frames=frames, grasps=grasps, without_grasp=without,
                      skipped=skipped, seconds=seconds, frame_id=frame_id or "", topics=dict(OUTPUT_TOPICS))


def _remove(path) -> None:
    import shutil

    path = pathlib.Path(path)
    if path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif path.exists():
        path.unlink()


def _release(held, needed, plan, d):
    """Forget the messages no planned depth image still needs once depth image d is done."""
    held["depth"].pop(d, None)
    for role, i in plan[d].items():
        if i is None:
            continue
        users = needed[role][i]
        users.remove(d)
        if not users:
            held[role].pop(i, None)


__all__ = ["BagError", "BagSummary", "RosMessageError", "bag_storage", "detect_in_bag", "open_writer",
           "read_messages", "write_camera_bag"]
