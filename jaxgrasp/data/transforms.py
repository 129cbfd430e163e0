"""Per-sample transforms: one 2x3 affine per sample moves the pixels and the grasp rectangles together.

This module owns the geometry (crop, resize, rotation, zoom, flips composed into one matrix), the warp of
images and of rectangle corners with that matrix, the photometric changes (contrast, noise), the network
input (channel choice and GG-CNN normalisation) and the record one sample becomes (input image, target maps
rendered *after* the warp, padded ground-truth rectangles). It knows nothing about grain or batching
(`jaxgrasp.data.pipeline`) and reads no files (the readers do).

Conventions:

* Matrices map source pixel coordinates (x = column, y = row, pixel centres at integers) to output pixel
  coordinates, forward, as `cv2.warpAffine` takes them. Resizing a region is a scale about the region's
  centre, which with integer pixel centres is exact (the region's outer pixel edges land on the output's
  outer edges), so nothing here needs a half-pixel fudge.
* Rotation angles are degrees, positive anti-clockwise on screen (the grasp-angle convention of
  `jaxgrasp.grasp`): a grasp at theta comes out at theta + angle. Flips mirror the rectangles too; the
  mirrored corner winding is harmless because angles and widths are read from the p0->p1 edge alone.
* Both depth and RGB are warped with bilinear interpolation and BORDER_REPLICATE. Bilinear because GG-CNN
  rotates and zooms depth bilinearly (so inputs match the published models) and because depth reaches us
  in-painted, so there are no zero holes for it to smear. Replicate because the only alternative that keeps
  real-looking values, reflection, mirrors objects into the border without their grasp labels, while
  replicate only stretches the edge pixels.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from jaxgrasp.data.config import CROP_POLICIES, ROTATE_MODES, PipelineConfig, input_channels
from jaxgrasp.data.depth import normalise_depth
from jaxgrasp.grasp import MAP_KEYS, render_grasp_maps

# ------------------------------------------------------------------------------------ affine algebra


def translation(tx: float, ty: float) -> np.ndarray:
    """3x3 matrix adding (tx, ty)."""
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def scaling(sx: float, sy: float | None = None) -> np.ndarray:
    """3x3 matrix scaling about the origin (sy defaults to sx)."""
    sy = sx if sy is None else sy
    return np.array([[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]])


def rotation(degrees: float) -> np.ndarray:
    """3x3 rotation about the origin, positive anti-clockwise on screen (y down); cv2.getRotationMatrix2D's
    sense, so a grasp angle theta (atan2(-dy, dx)) becomes theta + degrees."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def flipping(horizontal: bool, vertical: bool) -> np.ndarray:
    """3x3 mirror about the origin's vertical axis (horizontal flip) and/or horizontal axis."""
    return scaling(-1.0 if horizontal else 1.0, -1.0 if vertical else 1.0)


def compose(*matrices: np.ndarray) -> np.ndarray:
    """Product of 3x3 (or 2x3) matrices applied right to left: compose(A, B) maps x to A(B(x))."""
    out = np.eye(3)
    for m in matrices:
        out = out @ _as_3x3(m)
    return out


def _as_3x3(matrix) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape == (2, 3):
        m = np.vstack([m, [0.0, 0.0, 1.0]])
    if m.shape != (3, 3):
        raise ValueError(f"expected a 2x3 or 3x3 affine matrix, got shape {m.shape}")
    return m


def warp_points(points, matrix) -> np.ndarray:
    """Points (..., 2) of (x, y) mapped by the affine `matrix`; float64, same shape."""
    p = np.asarray(points, dtype=np.float64)
    m = _as_3x3(matrix)
    return p @ m[:2, :2].T + m[:2, 2]


def warp_image(image: np.ndarray, matrix, size: tuple[int, int], *, interpolation: int = cv2.INTER_LINEAR,
               clamp_box: tuple[float, float, float, float] | None = None) -> np.ndarray:
    """`image` (H, W) or (H, W, C) resampled to `size` = (width, height) through the forward affine `matrix`.

    Samples outside the image repeat its edge pixels (BORDER_REPLICATE). With `clamp_box` = (x0, y0, x1, y1),
    in source pixel coordinates, samples are clamped to that box instead, which is what a replicate-padded
    crop of the box would give, in a single interpolation (the expansion's crop-then-pad step needs this).
    """
    w, h = int(size[0]), int(size[1])
    m = _as_3x3(matrix)
    if clamp_box is None:
        return cv2.warpAffine(image, m[:2], (w, h), flags=interpolation, borderMode=cv2.BORDER_REPLICATE)
    inv = np.linalg.inv(m)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x0, y0, x1, y1 = clamp_box
    map_x = np.clip(inv[0, 0] * xs + inv[0, 1] * ys + inv[0, 2], x0, x1).astype(np.float32)
    map_y = np.clip(inv[1, 0] * xs + inv[1, 1] * ys + inv[1, 2], y0, y1).astype(np.float32)
    return cv2.remap(image, map_x, map_y, interpolation=interpolation, borderMode=cv2.BORDER_REPLICATE)


def region_to_output(centre: tuple[float, float], region: float, output: int) -> np.ndarray:
    """3x3 matrix taking the square of side `region` source pixels centred at `centre` onto an output of
    `output` x `output` pixels (centre to centre, scale output / region)."""
    half = (output - 1) / 2.0
    return compose(translation(half, half), scaling(output / region), translation(-centre[0], -centre[1]))


# ------------------------------------------------------------------------------------------ geometry


def crop_centre(frame_shape: tuple[int, int], crop_size: int, rectangles: np.ndarray | None = None,
                policy: str = "centre") -> tuple[float, float]:
    """Centre (x, y) of the square crop, as GG-CNN places it: the crop's integer top-left corner is the
    anchor minus crop_size // 2, clamped so the crop stays inside the frame (when it fits).

    policy 'centre': anchor = image centre (the default, label-free). 'label-centre': anchor = mean corner of
    the ground-truth rectangles, truncated to integers like GG-CNN's `gtbbs.center`; this uses the labels to
    place the input, i.e. it tells the network where the grasps are, and exists only to compare with
    published GG-CNN numbers. Without rectangles it falls back to the image centre.
    """
    if policy not in CROP_POLICIES:
        raise ValueError(f"crop policy {policy!r}: expected one of {CROP_POLICIES}")
    h, w = frame_shape
    corners = []
    for side, axis in ((w, 0), (h, 1)):
        if policy == "label-centre" and rectangles is not None and len(rectangles):
            anchor = int(np.asarray(rectangles, dtype=np.float64)[..., axis].mean())
            lo = anchor - crop_size // 2
            corners.append(min(max(lo, 0), side - crop_size) if side >= crop_size else (side - crop_size) // 2)
        else:
            corners.append((side - crop_size) // 2)
    return corners[0] + (crop_size - 1) / 2.0, corners[1] + (crop_size - 1) / 2.0


def sample_matrix(centre: tuple[float, float], crop_size: int, input_size: int, *, rotation_deg: float = 0.0,
                  zoom: float = 1.0, flip_horizontal: bool = False, flip_vertical: bool = False) -> np.ndarray:
    """The one 3x3 matrix of a training/evaluation sample: about the crop centre, flip, rotate, then zoom
    (GG-CNN's zoom: keep the central zoom * crop_size region) and resize the crop to input_size."""
    if not 0 < zoom <= 1e6:
        raise ValueError(f"zoom must be positive, got {zoom}")
    return compose(
        region_to_output((0.0, 0.0), zoom * crop_size, input_size),
        rotation(rotation_deg),
        flipping(flip_horizontal, flip_vertical),
        translation(-centre[0], -centre[1]),
    )


def draw_augmentation(rng: np.random.Generator, config: PipelineConfig) -> dict:
    """Random parameters of one sample's augmentation, drawn in a fixed order from `rng` (so a record's
    augmentation depends only on the rng grain derives from (seed, record index))."""
    if config.rotate not in ROTATE_MODES:
        raise ValueError(f"rotate={config.rotate!r}: expected one of {ROTATE_MODES}")
    u = rng.random(6)
    if config.rotate == "random":
        angle = (2.0 * u[0] - 1.0) * config.max_rotation_deg
    elif config.rotate == "90":
        angle = 90.0 * min(int(u[0] * 4), 3)
    else:
        angle = 0.0
    zmin, zmax = config.zoom_range
    # Drawn after the six above, so that configs without colour jitter keep their earlier draws.
    v = rng.random(4) if (config.saturation or config.colour) else np.full(4, 0.5)
    return {
        "rotation_deg": float(angle),
        "zoom": float(zmin + (zmax - zmin) * u[1]),
        "flip_horizontal": bool(config.flip and u[2] < 0.5),
        "flip_vertical": bool(config.flip and u[3] < 0.5),
        "contrast": float(1.0 + config.contrast * (2.0 * u[4] - 1.0)),
        "noise_seed": int(u[5] * 2**31),
        "saturation": float(1.0 + config.saturation * (2.0 * v[0] - 1.0)),
        "colour_gain": tuple(float(1.0 + config.colour * (2.0 * g - 1.0)) for g in v[1:]),
    }


NO_AUGMENTATION = {"rotation_deg": 0.0, "zoom": 1.0, "flip_horizontal": False, "flip_vertical": False,
                   "contrast": 1.0, "noise_seed": 0, "saturation": 1.0, "colour_gain": (1.0, 1.0, 1.0)}


# ------------------------------------------------------------------------------------------- samples


def frame_shape_of(sample, config: PipelineConfig) -> tuple[int, int]:
    """(H, W) of the sample's images; checks the channels the config asks for are there and agree."""
    shapes = {}
    for key, wanted in (("depth", config.use_depth), ("rgb", config.use_rgb)):
        image = getattr(sample, key)
        if wanted and image is None:
            raise ValueError(f"sample {sample.name!r}: use_{key}=True but the sample has no {key} image "
                             f"(open the reader with use_{key}=True, or set use_{key}=False)")
        if wanted:
            shapes[key] = tuple(image.shape[:2])
    if not shapes:
        raise ValueError("use_depth and use_rgb are both False: the network would get no input channel")
    if len(set(shapes.values())) > 1:
        raise ValueError(f"sample {sample.name!r}: depth {shapes['depth']} and rgb {shapes['rgb']} differ in size")
    return next(iter(shapes.values()))


def input_image(depth: np.ndarray | None, rgb: np.ndarray | None, *, contrast: float = 1.0,
                noise_std: float = 0.0, rng: np.random.Generator | None = None, saturation: float = 1.0,
                colour_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """(H, W, C) float32 network input from already-warped images: depth channel first (GG-CNN's
    `normalise`: minus its mean, clipped to [-1, 1]), then RGB (/255 minus the mean over all its pixels and
    channels, GG-CNN's `Image.normalise`). Colour jitter, RGB only, before the mean is taken: `colour_gain`
    scales each channel (white balance), `saturation` blends with the grey image (0: grey, 1: unchanged).
    `contrast` scales the RGB about its mean (depth is left alone: scaling relative depth would change object
    heights). Gaussian noise of std `noise_std` (metres for depth, [0, 1] units for RGB) is added to every
    channel."""
    first = depth if depth is not None else rgb
    channels = input_channels(depth is not None, rgb is not None)
    image = np.empty(first.shape[:2] + (channels,), np.float32)  # filled in place: no concatenate copies
    if depth is not None:
        image[..., 0] = normalise_depth(depth)
    if rgb is not None:
        colour = image[..., channels - 3:]
        np.multiply(rgb, np.float32(1.0 / 255.0), out=colour, dtype=np.float32)
        if tuple(colour_gain) != (1.0, 1.0, 1.0):
            colour *= np.asarray(colour_gain, np.float32)
        if saturation != 1.0:
            grey = colour @ np.asarray([0.299, 0.587, 0.114], np.float32)  # ITU-R 601 luma, as OpenCV's
            colour *= np.float32(saturation)
            colour += (np.float32(1.0 - saturation) * grey)[..., None]
        colour -= colour.mean(dtype=np.float64)
        if contrast != 1.0:
            colour *= np.float32(contrast)
    if noise_std > 0:
        image += rng.standard_normal(image.shape, dtype=np.float32) * np.float32(noise_std)
    return image


def transform_sample(sample, config: PipelineConfig, rng: np.random.Generator | None, *,
                     augment: bool) -> dict[str, np.ndarray]:
    """One sample -> the record of one batch row: 'image' (S, S, C) float32, the target maps of
    `render_grasp_maps` at (S, S), 'rectangles' (K, 4, 2) float32 in output pixels (zero padded),
    'num_rectangles' int32 and 'object_ids' (K,) int32 (-1 for padding and for unlabelled objects).

    All of it goes through the one matrix of `sample_matrix`. The maps are rendered from every warped
    rectangle (the renderer clips at the border); the listed rectangles are those whose centre lies in the
    output, the first K of them in file order.
    """
    size = config.input_size
    crop_size = config.crop_size or size
    frame = frame_shape_of(sample, config)
    rects = np.asarray(sample.rectangles, dtype=np.float64).reshape(-1, 4, 2)
    params = draw_augmentation(rng, config) if augment else NO_AUGMENTATION
    centre = crop_centre(frame, crop_size, rects, config.crop)
    matrix = sample_matrix(centre, crop_size, size, rotation_deg=params["rotation_deg"], zoom=params["zoom"],
                           flip_horizontal=params["flip_horizontal"], flip_vertical=params["flip_vertical"])
    depth = warp_image(sample.depth, matrix, (size, size)) if config.use_depth else None
    rgb = warp_image(sample.rgb, matrix, (size, size)) if config.use_rgb else None
    noise_rng = np.random.default_rng(params["noise_seed"])
    image = input_image(depth, rgb, contrast=params["contrast"], noise_std=config.noise_std if augment else 0.0,
                        rng=noise_rng, saturation=params["saturation"], colour_gain=params["colour_gain"])
    warped = warp_points(rects, matrix)
    record = dict(render_grasp_maps(warped, (size, size)))
    record["image"] = image
    record.update(pad_rectangles(warped, sample.object_ids, size, config.max_rectangles))
    return record


def pad_rectangles(rectangles: np.ndarray, object_ids, size: int, max_rectangles: int) -> dict[str, np.ndarray]:
    """Fixed-shape ground truth: the rectangles whose centre lies in the size x size output (first K)."""
    k = int(max_rectangles)
    centres = rectangles.mean(axis=1) if len(rectangles) else np.zeros((0, 2))
    inside = np.all((centres >= -0.5) & (centres <= size - 0.5), axis=1)
    keep = np.flatnonzero(inside)[:k]
    out = np.zeros((k, 4, 2), dtype=np.float32)
    out[: len(keep)] = rectangles[keep]
    ids = np.full(k, -1, dtype=np.int32)
    if object_ids is not None:
        ids[: len(keep)] = np.asarray(object_ids)[keep]
    return {"rectangles": out, "num_rectangles": np.int32(len(keep)), "object_ids": ids}


def empty_record(config: PipelineConfig) -> dict[str, np.ndarray]:
    """A record of zeros with the shapes and dtypes of `transform_sample`'s (for padding rows)."""
    s, k = config.input_size, config.max_rectangles
    record = {key: np.zeros((s, s), np.int32 if key == "angle_class" else np.float32) for key in MAP_KEYS}
    record["image"] = np.zeros((s, s, config.in_channels), np.float32)
    record.update(rectangles=np.zeros((k, 4, 2), np.float32), num_rectangles=np.int32(0),
                  object_ids=np.full(k, -1, np.int32))
    return record
