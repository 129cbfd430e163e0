"""The paper's offline data expansion: N rotated and shifted 320x320 copies of every image, in Cornell format.

Per output image the recipe is: pad the frame by `pad` (80) px a side and resize it back to the frame size
(a zoom-out), centre-crop `crop` (351) px, replicate-pad `replicate_pad` (75) px a side (to 501), rotate by
an angle uniform in [-max_rotation_deg, max_rotation_deg) (default [-90, 90): every grasp orientation, a
grasp being its own 180-degree twin) about the 501 centre, shift by up to +-`max_shift` (50) px on each
axis, and resize to `output_size` (320).

All of it is one affine matrix from the source frame to the output (`expansion_matrix`), applied to the
images with `jaxgrasp.data.transforms.warp_image` and to the rectangle corners with `warp_points`, so labels
move exactly with the pixels. The one step that is not affine, the replicate padding of the 351 crop, is
the warp's `clamp_box`: samples are clamped to the crop's pixels, which is what padding the crop by
replicating its edge gives, with a single interpolation. Pad-and-resize scales x by W / (W + 2 pad) and y by
H / (H + 2 pad) (0.8 and 0.75 at 640x480), about the pixel-centre grid (x' = (x + pad + 0.5) s - 0.5): the
recipe's own slight anisotropy, which the rectangles follow (they become slightly non-rectangular when
rotated; `Grasp.from_rectangle` reads them from the p0->p1 and p1->p2 edges as for real Cornell labels).

Rectangles (and negatives) with a corner outside the output frame, or outside the 351 crop (those pixels
are only replicated edge), are dropped and counted. An output left without any positive rectangle is not
written (counted too). Output k of input i is drawn from `np.random.default_rng([seed, i])` (the k-th of
its draws), so the result does not depend on the order inputs are processed in. A manifest
(`expand_manifest.json`) records, per written sample, its source sample and parameters: augmented copies of
one image must stay in the same split.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os

import cv2
import numpy as np

from jaxgrasp.data.transforms import compose, region_to_output, rotation, scaling, translation, warp_image, warp_points

logger = logging.getLogger(__name__)

MANIFEST_FILE = "expand_manifest.json"


@dataclasses.dataclass(frozen=True)
class ExpandConfig:
    """The expansion recipe; the defaults are the paper's."""

    factor: int = 10  # output images per input image
    pad: int = 80  # px added on each side before resizing back to the frame size
    crop: int = 351  # centre crop of the resized frame
    replicate_pad: int = 75  # px of edge replication on each side of the crop (351 + 2*75 = 501)
    max_rotation_deg: float = 90.0  # rotation uniform in [-max, max)
    max_shift: float = 50.0  # shift uniform in [-max, max] px on each axis, in the padded (501) frame
    output_size: int = 320
    seed: int = 0

    def __post_init__(self):
        if self.factor < 1:
            raise ValueError(f"factor must be >= 1, got {self.factor}")
        if self.pad < 0 or self.crop < 1 or self.replicate_pad < 0 or self.output_size < 1:
            raise ValueError("pad and replicate_pad must be >= 0, crop and output_size >= 1, got "
                             f"{self.pad}, {self.replicate_pad}, {self.crop}, {self.output_size}")
        if self.max_shift < 0 or self.max_rotation_deg < 0:
            raise ValueError(f"max_shift and max_rotation_deg must be >= 0, got {self.max_shift}, "
                             f"{self.max_rotation_deg}")

    @property
    def padded_size(self) -> int:
        return self.crop + 2 * self.replicate_pad


@dataclasses.dataclass(frozen=True)
class ExpandedSample:
    """One output image and its labels (in output pixels), with the draw that made it."""

    rgb: np.ndarray | None
    depth: np.ndarray | None
    rectangles: np.ndarray
    negatives: np.ndarray | None
    object_ids: np.ndarray | None
    rotation_deg: float
    shift: tuple[float, float]
    dropped: int  # positive rectangles dropped (outside the frame or the crop)


def expansion_matrix(frame_shape: tuple[int, int], config: ExpandConfig, rotation_deg: float,
                     shift: tuple[float, float]) -> tuple[np.ndarray, tuple[float, float, float, float],
                                                          np.ndarray]:
    """(3x3 source -> output matrix, clamp box of the crop in source pixels, 3x3 source -> crop matrix)."""
    h, w = frame_shape
    sx, sy = w / (w + 2.0 * config.pad), h / (h + 2.0 * config.pad)
    pad_and_resize = compose(translation(-0.5, -0.5), scaling(sx, sy),
                             translation(config.pad + 0.5, config.pad + 0.5))
    to_crop = compose(translation(-((w - config.crop) // 2), -((h - config.crop) // 2)), pad_and_resize)
    centre = (config.padded_size - 1) / 2.0
    crop_to_output = compose(
        region_to_output((centre, centre), config.padded_size, config.output_size),
        translation(centre + shift[0], centre + shift[1]),
        rotation(rotation_deg),
        translation(-centre, -centre),
        translation(config.replicate_pad, config.replicate_pad),
    )
    inv = np.linalg.inv(to_crop)
    (x0, y0), (x1, y1) = warp_points(np.array([[0.0, 0.0], [config.crop - 1.0, config.crop - 1.0]]), inv)
    return compose(crop_to_output, to_crop), (x0, y0, x1, y1), to_crop


def _inside(rects: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(N,) True where all 4 corners of each rectangle lie in the square [lo, hi]^2."""
    if len(rects) == 0:
        return np.zeros(0, dtype=bool)
    return np.all((rects >= lo) & (rects <= hi), axis=(1, 2))


def expand_sample(sample, rng: np.random.Generator, config: ExpandConfig) -> list[ExpandedSample]:
    """`config.factor` expanded copies of one GraspSample (its rgb and/or depth, whichever it has)."""
    shape = sample.shape if hasattr(sample, "shape") else None
    if shape is None:
        images = [im for im in (sample.rgb, sample.depth) if im is not None]
        if not images:
            raise ValueError(f"sample {sample.name!r} has neither rgb nor depth: nothing to expand")
        shape = images[0].shape[:2]
    h, w = shape
    if min(h, w) < config.crop:
        raise ValueError(f"sample {sample.name!r} is {w}x{h}: smaller than the {config.crop} px crop")
    rects = np.asarray(sample.rectangles, dtype=np.float64).reshape(-1, 4, 2)
    negatives = None if sample.negatives is None else np.asarray(sample.negatives, np.float64).reshape(-1, 4, 2)
    size = (config.output_size, config.output_size)
    frame_lo, frame_hi = -0.5, config.output_size - 0.5
    out = []
    for _ in range(config.factor):
        angle = float(rng.uniform(-config.max_rotation_deg, config.max_rotation_deg))
        shift = tuple(float(v) for v in rng.uniform(-config.max_shift, config.max_shift, 2))
        matrix, box, to_crop = expansion_matrix((h, w), config, angle, shift)

        def keep(r, matrix=matrix, to_crop=to_crop):  # wholly inside the output and the crop's real pixels
            return _inside(warp_points(r, matrix), frame_lo, frame_hi) & \
                _inside(warp_points(r, to_crop), -0.5, config.crop - 0.5)

        kept = keep(rects)
        new_neg = None
        if negatives is not None:
            new_neg = warp_points(negatives[keep(negatives)], matrix)
        ids = None if sample.object_ids is None else np.asarray(sample.object_ids)[kept]
        out.append(ExpandedSample(
            rgb=None if sample.rgb is None else warp_image(sample.rgb, matrix, size, clamp_box=box),
            depth=None if sample.depth is None else warp_image(sample.depth, matrix, size, clamp_box=box,
                                                              interpolation=cv2.INTER_LINEAR),
            rectangles=warp_points(rects[kept], matrix), negatives=new_neg, object_ids=ids,
            rotation_deg=angle, shift=shift, dropped=int((~kept).sum())))
    return out


def _load_available(readers: list, index: int):
    """Sample `index` with rgb and depth, else whichever one the format has (the first reader that works)."""
    first_error = None
    for reader in readers:
        try:
            return reader[index]
        except Exception as e:  # noqa: BLE001 - try the next channel combination, report the first error
            first_error = first_error or e
    raise first_error


def open_for_expansion(dataset: str, path) -> list:
    """Readers of `path` asking for rgb+depth, rgb only, depth only (in that order of preference)."""
    from jaxgrasp.data import open_dataset

    readers = []
    for use_rgb, use_depth in ((True, True), (True, False), (False, True)):
        try:
            readers.append(open_dataset(dataset, path, use_rgb=use_rgb, use_depth=use_depth))
        except TypeError:  # a reader without one of these options
            continue
    if not readers:
        readers.append(open_dataset(dataset, path))
    return readers


def expand_dataset(dataset: str, path, out_dir, config: ExpandConfig, *, progress: bool = True) -> dict:
    """Expand every sample of the `dataset` reader on `path` into `out_dir` (Cornell layout, flat folder).

    Returns counts: inputs, failed inputs, outputs written, outputs without rectangles (not written),
    rectangles kept and dropped, and the output folder. Inputs that fail to load are logged (WARNING, with
    the error, which names the file) and skipped.
    """
    from jaxgrasp.data.cornell import write_cornell_sample

    readers = open_for_expansion(dataset, path)
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    counts = {"inputs": len(readers[0]), "failed_inputs": 0, "written": 0, "empty_not_written": 0,
              "rectangles_kept": 0, "rectangles_dropped": 0, "out": out_dir}
    manifest = {"config": dataclasses.asdict(config), "dataset": dataset, "source": os.fspath(path),
                "samples": []}
    indices = range(len(readers[0]))
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, unit="image", desc=f"expand x{config.factor}")
    for i in indices:
        try:
            sample = _load_available(readers, i)
        except Exception as e:  # noqa: BLE001 - one bad input must not stop the expansion
            logger.warning("skipped input sample %d: %s: %s", i, type(e).__name__, e)
            counts["failed_inputs"] += 1
            continue
        for k, item in enumerate(expand_sample(sample, np.random.default_rng([config.seed, i]), config)):
            counts["rectangles_dropped"] += item.dropped
            if len(item.rectangles) == 0:
                counts["empty_not_written"] += 1
                continue
            index = counts["written"]
            write_cornell_sample(out_dir, index, rgb=item.rgb, depth=item.depth, rectangles=item.rectangles,
                                 negatives=item.negatives, object_ids=item.object_ids)
            counts["written"] += 1
            counts["rectangles_kept"] += len(item.rectangles)
            manifest["samples"].append({"name": f"pcd{index:04d}", "source": sample.name, "source_index": i,
                                        "copy": k, "rotation_deg": item.rotation_deg, "shift": list(item.shift),
                                        "rectangles": len(item.rectangles), "dropped": item.dropped})
    with open(os.path.join(out_dir, MANIFEST_FILE), "w") as f:
        json.dump(manifest, f, indent=1)
    return counts
