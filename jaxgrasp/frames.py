"""Camera frame <-> network input, exactly as training saw it: the input spec, the frame checks, the crop and
normalisation, and the map from input pixels back to full-frame pixels.

numpy/OpenCV only (no JAX, no torch), so that the robot side (`GraspDetector.from_export`) shares it with
the JAX side. The crop and normalisation are the training pipeline's own functions (`crop_centre`,
`sample_matrix`, `warp_image`, `input_image` of `jaxgrasp.data.transforms`, `inpaint_depth` as the readers
use it), not copies, so a frame is preprocessed like an evaluation sample.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from jaxgrasp.data.config import CHANNELS, input_channels
from jaxgrasp.data.depth import depth_holes, inpaint_depth
from jaxgrasp.data.transforms import (
    crop_centre,
    input_image,
    sample_matrix,
    warp_image,
    warp_points,
)
from jaxgrasp.grasp import Grasp

NORMALISATION = "ggcnn"  # depth minus its mean clipped to [-1, 1]; rgb / 255 minus its mean (input_image)
MAX_MEDIAN_DEPTH_M = 20.0  # a median beyond this is not a table-top scene in metres: millimetres, most likely


class FrameError(ValueError):
    """A camera frame the network cannot take as it is (shape, dtype, units, a missing channel)."""


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """What the network was trained on: which channels, the square crop of the frame and its resize.

    `crop` is the training run's evaluation crop policy; a frame has no labels, so detection always crops
    at the frame centre (what 'centre' does, and what 'label-centre' falls back to without rectangles).
    """

    channels: tuple[str, ...] = ("depth",)
    input_size: int = 128
    crop_size: int = 300
    crop: str = "centre"
    normalisation: str = NORMALISATION
    depth_units: str = "metres"

    def __post_init__(self):
        channels = tuple(self.channels)
        object.__setattr__(self, "channels", channels)
        if not channels or any(c not in CHANNELS for c in channels) or len(set(channels)) != len(channels):
            raise ValueError(f"input channels must be some of {CHANNELS} (depth first), got {channels}")
        if channels != tuple(c for c in CHANNELS if c in channels):
            raise ValueError(f"input channels must be in the network's order {CHANNELS}, got {channels}")
        if self.normalisation != NORMALISATION:
            raise ValueError(f"unknown normalisation {self.normalisation!r}; this version knows {NORMALISATION!r}")
        for name in ("input_size", "crop_size"):
            if int(getattr(self, name)) < 8:
                raise ValueError(f"{name} must be at least 8 pixels, got {getattr(self, name)}")

    @property
    def in_channels(self) -> int:
        return input_channels("depth" in self.channels, "rgb" in self.channels)

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["channels"] = list(self.channels)
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "InputSpec":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"input spec has unknown field(s) {unknown}; expected some of {sorted(known)}")
        return cls(**{k: tuple(v) if k == "channels" else v for k, v in values.items()})


def input_spec_from_config(stored: Mapping[str, Any] | None, frame_scale: float = 1.0) -> tuple[InputSpec, str]:
    """(InputSpec, where it came from) of a training configuration (`TrainConfig`'s fields as a dict, e.g. the
    one a checkpoint stores); fields it lacks take `InputSpec`'s defaults, which are TrainConfig's (a test
    holds them equal), and the note says so (an import_torch checkpoint stores no config at all).
    `frame_scale`: camera pixels per pixel of the training images (a reader's `frame_scale`; crops of frames)."""
    default = InputSpec()
    defaults = {"use_depth": "depth" in default.channels, "use_rgb": "rgb" in default.channels,
                "input_size": default.input_size, "crop_size": default.crop_size, "crop": default.crop}
    if not stored:
        values, note = defaults, "TrainConfig defaults (the checkpoint stores no config)"
    else:
        missing = [k for k in defaults if k not in stored]
        values = {k: stored.get(k, v) for k, v in defaults.items()}
        note = "checkpoint config" + (f" (TrainConfig defaults for {', '.join(missing)})" if missing else "")
    channels = tuple(c for c, on in zip(CHANNELS, (values["use_depth"], values["use_rgb"])) if on)
    crop_size = values["crop_size"] or values["input_size"]  # TrainConfig: a crop_size of None means no resize
    spec = InputSpec(channels=channels, input_size=int(values["input_size"]),
                     crop_size=int(round(crop_size * frame_scale)),
                     crop=values["crop"])
    return spec, note


def checkpoint_input_spec(recorded: Mapping[str, Any] | None, config: Mapping[str, Any] | None
                          ) -> tuple[InputSpec, str]:
    """(InputSpec, where it came from) of a checkpoint: the spec recorded with it at training time (its
    'input' item), else the one its stored configuration implies (checkpoints written before the item
    existed, and imports, which store neither)."""
    if recorded:
        return InputSpec.from_dict(recorded), "checkpoint input spec"
    return input_spec_from_config(config)


# ----------------------------------------------------------------------------------------- checks


def check_depth(depth, depth_scale: float | None = None) -> np.ndarray:
    """(H, W) float32 depth in metres, holes (NaN, 0, negative) kept, or a FrameError saying what is wrong."""
    if depth_scale is not None and not depth_scale > 0:
        raise FrameError(f"depth_scale (--depth-scale) is metres per depth unit and must be > 0, got {depth_scale}"
                         + (": the sign is wrong" if depth_scale < 0 else ""))
    d = np.asarray(depth)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[:, :, 0]
    if d.ndim != 2:
        raise FrameError(f"depth must be an (H, W) array in metres, got shape {d.shape}")
    if np.issubdtype(d.dtype, np.integer) and depth_scale is None:
        raise FrameError(f"depth has integer dtype {d.dtype}: raw sensor units (millimetres on most depth "
                         f"cameras), not metres; pass depth_scale=0.001 (train.predict: --depth-scale 0.001) "
                         f"to convert millimetres to metres")
    if not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)) or d.dtype == bool:
        raise FrameError(f"depth must be a float array in metres, got dtype {d.dtype}")
    d = d.astype(np.float32) * np.float32(1.0 if depth_scale is None else depth_scale)
    valid = ~depth_holes(d)
    if not valid.any():
        raise FrameError(f"depth {d.shape} has no valid pixel: all NaN, zero or negative")
    median = float(np.median(d[valid]))
    if median > MAX_MEDIAN_DEPTH_M:
        raise FrameError(f"depth median is {median:.1f}: this looks like millimetres, the network expects "
                         f"metres; pass depth_scale=0.001 (train.predict: --depth-scale 0.001)")
    return d


def check_rgb(rgb) -> np.ndarray:
    """(H, W, 3) uint8 RGB, or a FrameError that says how to convert what was given."""
    c = np.asarray(rgb)
    if c.ndim == 2:
        raise FrameError(f"rgb must be (H, W, 3) uint8, got a grey (H, W) image {c.shape}; "
                         f"use np.repeat(grey[:, :, None], 3, axis=2)")
    if c.ndim != 3 or c.shape[2] not in (3,):
        hint = "; drop the alpha channel with rgb[:, :, :3]" if c.ndim == 3 and c.shape[2] == 4 else ""
        raise FrameError(f"rgb must be (H, W, 3) uint8, got shape {c.shape}{hint}")
    if c.dtype != np.uint8:
        hint = (" (if it is in [0, 1]: (rgb * 255).round().astype(np.uint8))"
                if np.issubdtype(c.dtype, np.floating) else "")
        raise FrameError(f"rgb must be uint8 in 0..255, got dtype {c.dtype}{hint}")
    return c


def check_frame(spec: InputSpec, depth=None, rgb=None, depth_scale: float | None = None
                ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The checked (depth in metres, rgb) the network takes; a channel it was not trained on is dropped."""
    for name, image in (("depth", depth), ("rgb", rgb)):
        if name in spec.channels and image is None:
            raise FrameError(f"the network was trained on {' + '.join(spec.channels)} but {name} was not given "
                             f"(pass {name}=...; train.predict: --{name} FILE)")
    d = check_depth(depth, depth_scale) if depth is not None else None
    c = check_rgb(rgb) if rgb is not None else None
    if d is not None and c is not None and d.shape != c.shape[:2]:
        raise FrameError(f"depth {d.shape} and rgb {c.shape[:2]} differ in size: register them to one frame first")
    shape = (d if d is not None else c).shape[:2]
    if min(shape) < spec.crop_size:
        raise FrameError(f"frame {shape[1]}x{shape[0]} is smaller than the {spec.crop_size}-px square crop the "
                         f"network was trained with (crop_size)")
    return (d if "depth" in spec.channels else None), (c if "rgb" in spec.channels else None)


# --------------------------------------------------------------------------------- frame <-> input


@dataclasses.dataclass(frozen=True)
class PreparedFrame:
    """The network input of one frame and the 3x3 matrix taking frame pixels to input pixels."""

    image: np.ndarray  # (S, S, C) float32
    matrix: np.ndarray  # 3x3, frame (x, y) -> input (x, y)
    frame_shape: tuple[int, int]  # (H, W)
    depth: np.ndarray | None  # the in-painted full-frame depth in metres (for drawing, deprojection)


def prepare_frame(spec: InputSpec, depth=None, rgb=None, depth_scale: float | None = None) -> PreparedFrame:
    """Check, in-paint holes (as the readers do), crop the crop_size square at the frame centre, resize to
    input_size and normalise: the same functions as the training pipeline without augmentation."""
    d, c = check_frame(spec, depth, rgb, depth_scale)
    if d is not None:
        d = inpaint_depth(d)
    shape = (d if d is not None else c).shape[:2]
    matrix = sample_matrix(crop_centre(shape, spec.crop_size), spec.crop_size, spec.input_size)
    size = (spec.input_size, spec.input_size)
    image = input_image(warp_image(d, matrix, size) if d is not None else None,
                        warp_image(c, matrix, size) if c is not None else None)
    return PreparedFrame(image=image, matrix=matrix, frame_shape=tuple(shape), depth=d)


def to_frame(grasps, matrix) -> list[Grasp]:
    """Grasps in input pixels -> full-frame pixels through the inverse of the crop matrix: centre mapped,
    angle and opening width / jaw size from the mapped closing and jaw directions (for the detector's crop,
    a pure scale: widths times crop_size / input_size, angles unchanged)."""
    inverse = np.linalg.inv(np.asarray(matrix, dtype=np.float64))
    out = []
    for g in grasps:
        (x, y), = warp_points([[g.x, g.y]], inverse)
        closing = inverse[:2, :2] @ np.array([np.cos(g.angle), -np.sin(g.angle)])
        jaw = inverse[:2, :2] @ np.array([np.sin(g.angle), np.cos(g.angle)])
        out.append(Grasp(x=x, y=y, angle=np.arctan2(-closing[1], closing[0]), width=g.width * np.hypot(*closing),
                         length=g.length * np.hypot(*jaw), quality=g.quality))
    return out


# ------------------------------------------------------------------------------------------ files

DEPTH_FILE_KINDS = ".tiff/.tif (float metres, as Cornell's), .txt/.pcd (a Cornell point cloud), .npy, .png (16-bit)"


def read_depth_file(path) -> np.ndarray:
    """(H, W) depth from a file, as stored (holes kept, units unchanged: `check_depth` judges them).

    A float TIFF through `jaxgrasp.data.images.read_depth`; a Cornell PCD text file through
    `jaxgrasp.data.cornell.read_pcd_depth` (GG-CNN's conversion to metres); a .npy array; a 16-bit PNG as
    its raw integers (millimetres on most cameras: pass depth_scale).
    """
    import os

    import cv2

    from jaxgrasp.data.cornell import read_pcd_depth
    from jaxgrasp.data.images import read_depth

    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: depth file does not exist")
    if suffix in (".tif", ".tiff"):
        return read_depth(path, integers=True)  # a 16-bit TIFF as raw units, like a 16-bit PNG
    if suffix in (".txt", ".pcd"):
        return read_pcd_depth(path)
    if suffix == ".npy":
        return np.load(path, allow_pickle=False)
    if suffix == ".png":
        image = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if image is None or image.ndim != 2:
            raise FrameError(f"{path}: expected a single-channel (16-bit) depth PNG")
        return image
    raise FrameError(f"{path}: unknown depth file type {suffix!r}; expected {DEPTH_FILE_KINDS}")
