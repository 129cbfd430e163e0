"""Camera frames kept as an unlabelled data set in the Cornell layout, for `python -m train.label`.

    writer = CaptureWriter("my_objects/", every=10)          # or interval_s=2.0, or keep on a key press
    for frame in frames:
        writer.offer(frame, t_s=time.monotonic())            # keeps the frames the policy picks
    writer.save(frame)                                       # keeps this one (a key press)

Each kept frame is `pcdNNNNr.png` (colour), `pcdNNNNd.tiff` (float32 depth in metres, registered to the
colour image; holes stay 0 or NaN, the Cornell reader in-paints them) and `pcdNNNNcamera.json` (the
intrinsics and the depth scale the frame came with, so a grasp labelled later can be put into 3D). The
labels (`pcdNNNNcpos.txt` ...) are the labeller's to write: until then a frame is no sample of the reader.

Numbering continues after the highest `pcdNNNN` already in the folder, and no file is ever overwritten: each
file is written to a temporary name and linked to its final one, which fails when the name exists (another
capture into the same folder at the same time then takes the next number).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import re

import numpy as np

from jaxgrasp.data.images import depth_to_rgb, write_depth, write_rgb

NAME = re.compile(r"pcd(\d{4,})")
CAMERA_SUFFIX = "camera.json"


def next_number(folder: str | os.PathLike) -> int:
    """One past the highest pcdNNNN of any file in `folder` (0 for an empty or new folder)."""
    folder = pathlib.Path(folder)
    numbers = [int(m.group(1)) for p in folder.iterdir() if (m := NAME.match(p.name))] if folder.is_dir() else []
    return max(numbers, default=-1) + 1


def _write_new(path: pathlib.Path, write) -> None:
    """Write a file through `write(tmp_path)` and give it `path` only if no file has that name (FileExistsError)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")
    write(tmp)
    try:
        os.link(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


@dataclasses.dataclass
class CaptureWriter:
    """Keeps frames in `folder`: every `every`-th offered frame, at most one every `interval_s` seconds, or,
    with neither, only those passed to `save` (a key press). `saved` lists the prefixes written."""

    folder: str | os.PathLike
    every: int = 0
    interval_s: float = 0.0
    saved: list[str] = dataclasses.field(default_factory=list)

    def __post_init__(self):
        if self.every < 0 or not self.interval_s >= 0:
            raise ValueError(f"capture: every ({self.every}) and interval ({self.interval_s} s) must be >= 0")
        self.folder = pathlib.Path(self.folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise ValueError(f"{self.folder}: exists and is not a folder (--save takes a folder)")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.offered = 0
        self._last_t: float | None = None

    @property
    def policy(self) -> str:
        """What the writer keeps, in words."""
        if self.every:
            return "every frame" if self.every == 1 else f"every {self.every}th frame"
        if self.interval_s:
            return f"at most one frame every {self.interval_s:g} s"
        return "the frames you keep with a key press"

    def offer(self, frame, t_s: float | None = None) -> str | None:
        """Keep `frame` if the policy picks it (t_s: its time in seconds, for the interval); returns its prefix."""
        self.offered += 1
        keep = bool(self.every) and (self.offered - 1) % self.every == 0
        if self.interval_s and not self.every:
            keep = t_s is not None and (self._last_t is None or t_s - self._last_t >= self.interval_s)
        return self.save(frame, t_s) if keep else None

    def save(self, frame, t_s: float | None = None) -> str:
        """Write one `jaxgrasp.camera_grasps.CameraFrame` under the next free number; returns its prefix."""
        depth = np.asarray(frame.depth_m(), dtype=np.float32)
        rgb = frame.rgb if frame.rgb is not None else depth_to_rgb(depth)
        K = frame.intrinsics
        camera = {"intrinsics": dataclasses.asdict(K), "depth_scale": frame.depth_scale,
                  "depth_file_units": "metres", "stamp_ns": int(frame.stamp_ns), "frame_id": frame.frame_id}
        while True:
            number = next_number(self.folder)
            prefix = self.folder / f"pcd{number:04d}"
            try:  # the colour image claims the number; the others follow it
                _write_new(prefix.with_name(prefix.name + "r.png"), lambda p: write_rgb(p, rgb))
                break
            except FileExistsError:
                continue
        _write_new(prefix.with_name(prefix.name + "d.tiff"), lambda p: write_depth(p, depth))
        _write_new(prefix.with_name(prefix.name + CAMERA_SUFFIX),
                   lambda p: p.write_text(json.dumps(camera, indent=1) + "\n"))
        self._last_t = t_s
        self.saved.append(str(prefix))
        return str(prefix)


def add_save_arguments(parser, *, clock: str) -> None:
    """The --save flags of train.live and train.ros_bag (`clock` says which time --save-interval uses)."""
    group = parser.add_argument_group("capture into a data set (then: python -m train.label DIR)")
    group.add_argument("--save", metavar="DIR", default=None,
                       help="keep frames in DIR in the Cornell layout: pcdNNNNr.png, pcdNNNNd.tiff (metres), "
                            "pcdNNNNcamera.json (intrinsics, depth scale); numbering continues, nothing is "
                            "overwritten")
    group.add_argument("--save-every", type=int, default=0, metavar="N", help="keep every N-th frame")
    group.add_argument("--save-interval", type=float, default=0.0, metavar="S",
                       help=f"keep at most one frame every S seconds ({clock})")


def writer_from_args(folder: str | None, every: int, interval_s: float, *, default_every: int) -> CaptureWriter | None:
    """The CaptureWriter the --save flags ask for; with no policy flag, every `default_every`-th frame (0: key
    presses only)."""
    if folder is None:
        if every or interval_s:
            raise ValueError("--save-every / --save-interval need --save DIR")
        return None
    if every and interval_s:
        raise ValueError("--save-every and --save-interval: give one of them")
    return CaptureWriter(folder, every=every or (0 if interval_s else default_every), interval_s=interval_s)
