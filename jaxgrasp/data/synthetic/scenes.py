"""Scene rendering: a tilted table plane about 0.6-0.7 m from the camera with one object (single mode) or 3-6
non-overlapping objects (multi mode), in depth and RGB.

depth = table(x, y) - height(x, y) + sensor noise, quantised like a structured-light sensor; RGB is the object
colour shaded by the height gradient over a textured table with soft shadows.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from jaxgrasp.data.synthetic.config import SceneConfig
from jaxgrasp.data.synthetic.labels import Padded, assemble, object_grasps
from jaxgrasp.data.synthetic.shapes import SceneObject, make_object


@dataclasses.dataclass(frozen=True)
class SyntheticScene:
    """One rendered scene: the Cornell sample fields plus the ground truth the tests and plots need.

    rgb (H, W, 3) uint8; depth (H, W) float32 metres; rectangles (N, 4, 2) positives; negatives (M, 4, 2);
    object_ids (N,) int64 object index of each positive; labels (H, W) int16, 0 table and k + 1 object k;
    table_depth (H, W) float32 metres of the bare table (no noise); families: family of each object.
    """

    rgb: np.ndarray
    depth: np.ndarray
    rectangles: np.ndarray
    negatives: np.ndarray
    object_ids: np.ndarray
    labels: np.ndarray
    table_depth: np.ndarray
    families: tuple[str, ...]


def _paste(labels: np.ndarray, height: np.ndarray, k: int, o: SceneObject) -> None:
    if o.x0 < 0 or o.y0 < 0 or o.x0 + o.mask.shape[1] > labels.shape[1] or o.y0 + o.mask.shape[0] > labels.shape[0]:
        raise ValueError(f"object crop at ({o.x0}, {o.y0}) size {o.mask.shape} leaves the {labels.shape} image; "
                         "SceneConfig sizes or offsets are too large for the image")
    sl = np.s_[o.y0:o.y0 + o.mask.shape[0], o.x0:o.x0 + o.mask.shape[1]]
    labels[sl][o.mask] = k + 1
    height[sl][o.mask] = o.height[o.mask]


def _footprint_half(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Extent of the footprint about the crop centre: (left, right, up, down) in px."""
    ys, xs = np.nonzero(mask)
    c = (mask.shape[0] - 1) / 2
    return c - xs.min(), xs.max() - c, c - ys.min(), ys.max() - c


def _place_range(lo_ext: float, hi_ext: float, centre: float, region_half: float, limit: float):
    """Interval of object-centre coordinates keeping the footprint inside the region (when it fits) and
    within `limit` of the image centre."""
    lo = centre - min(limit, max(region_half - lo_ext, 0.0))
    hi = centre + min(limit, max(region_half - hi_ext, 0.0))
    return (lo, hi) if lo <= hi else (centre, centre)


def _table(rng: np.random.Generator, cfg: SceneConfig):
    """(table depth without noise, metres per pixel at the image centre)."""
    h, w = cfg.image_height, cfg.image_width
    d0 = rng.uniform(*cfg.table_depth_m)
    px_m = d0 / cfg.focal_px
    tilt = math.radians(rng.uniform(0, cfg.table_tilt_deg))
    azimuth = rng.uniform(0, 2 * math.pi)
    g = math.tan(tilt) * px_m
    x = np.arange(w, dtype=np.float32) - (w - 1) / 2
    y = np.arange(h, dtype=np.float32) - (h - 1) / 2
    table = (d0 + g * math.cos(azimuth) * x[None, :] + g * math.sin(azimuth) * y[:, None]).astype(np.float32)
    return table, px_m


def _draw_family(rng: np.random.Generator, cfg: SceneConfig) -> str:
    return cfg.families[int(rng.integers(len(cfg.families)))]


def _layout_single(rng, cfg, px_m):
    h, w = cfg.image_height, cfg.image_width
    family = _draw_family(rng, cfg)
    o = make_object(rng, family, 1.0, px_m)
    left, right, up, down = _footprint_half(o.mask)
    half = cfg.central_region_px / 2
    xr = _place_range(left, right, (w - 1) / 2, half, cfg.single_offset_px)
    yr = _place_range(up, down, (h - 1) / 2, half, cfg.single_offset_px)
    c = (o.mask.shape[0] - 1) // 2
    o.x0 = int(round(rng.uniform(*xr))) - c
    o.y0 = int(round(rng.uniform(*yr))) - c
    return [o]


def _layout_multi(rng, cfg, px_m):
    h, w = cfg.image_height, cfg.image_width
    target = int(rng.integers(cfg.multi_objects[0], cfg.multi_objects[1] + 1))
    occupied = np.zeros((h, w), np.uint8)
    objects = []
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.min_gap_px + 1,) * 2)
    half = cfg.central_region_px / 2
    for _ in range(4 * target):
        if len(objects) == target:
            break
        o = make_object(rng, _draw_family(rng, cfg), cfg.multi_size_scale, px_m)
        grown = cv2.dilate(o.mask.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        left, right, up, down = _footprint_half(o.mask)
        xr = _place_range(left, right, (w - 1) / 2, half, half)
        yr = _place_range(up, down, (h - 1) / 2, half, half)
        c = (o.mask.shape[0] - 1) // 2
        for _ in range(30):
            o.x0 = int(round(rng.uniform(*xr))) - c
            o.y0 = int(round(rng.uniform(*yr))) - c
            sl = np.s_[o.y0:o.y0 + o.mask.shape[0], o.x0:o.x0 + o.mask.shape[1]]
            if not (occupied[sl] & grown).any():
                occupied[sl] |= o.mask.astype(np.uint8)
                objects.append(o)
                break
    return objects


def _scene_grasps(objects, cfg):
    """Label image, height field and per-object grasps; objects left without a positive are dropped (their
    neighbours are re-labelled, since removing an object only frees space)."""
    h, w = cfg.image_height, cfg.image_width
    while True:
        labels = np.zeros((h, w), np.int16)
        height = np.zeros((h, w), np.float32)
        for k, o in enumerate(objects):
            _paste(labels, height, k, o)
        padded = Padded(labels, cfg)
        per_object = [object_grasps(padded, k, o.mask, o.x0, o.y0, cfg) for k, o in enumerate(objects)]
        graspable = [len(p) > 0 for p, _ in per_object]
        if all(graspable):
            return objects, labels, height, per_object
        objects = [o for o, g in zip(objects, graspable) if g]


def _window(objects, shape, margin: int):
    """Slices of the image box around all objects' crops, widened by margin: where shading work is needed."""
    h, w = shape
    y0 = max(min(o.y0 for o in objects) - margin, 0)
    x0 = max(min(o.x0 for o in objects) - margin, 0)
    y1 = min(max(o.y0 + o.mask.shape[0] for o in objects) + margin, h)
    x1 = min(max(o.x0 + o.mask.shape[1] for o in objects) + margin, w)
    return np.s_[y0:y1, x0:x1]


def _depth_image(rng, cfg, table, height, objects):
    """Table minus (slightly blurred) heights, plus low-frequency error and per-pixel noise, quantised."""
    h, w = table.shape
    bumps = rng.standard_normal((6, 8), dtype=np.float32) * np.float32(cfg.depth_bump_m)
    depth = table + cv2.resize(bumps, (w, h), interpolation=cv2.INTER_CUBIC)
    win = _window(objects, (h, w), 4)
    depth[win] -= cv2.GaussianBlur(height[win], (5, 5), 0.8)
    sigma = np.float32(rng.uniform(*cfg.depth_noise_m))
    depth += rng.standard_normal((h, w), dtype=np.float32) * sigma
    if cfg.depth_quantum_m > 0:
        q = np.float32(cfg.depth_quantum_m)
        depth = np.round(depth / q) * q
    return depth.astype(np.float32, copy=False)


def _rgb_image(rng, cfg, labels, height, objects, px_m):
    """Light, low-saturation table (white, grey, beige, pale wood) with soft blotches, lit from above at an
    angle: objects are Lambertian-shaded by their height gradient and cast soft shadows on the table."""
    h, w = labels.shape
    hsv = np.array([[[rng.uniform(0, 30), rng.uniform(0, 60), rng.uniform(150, 240)]]], np.uint8)
    base = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255
    coarse = cv2.resize(rng.standard_normal((5, 7), dtype=np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.standard_normal((30, 40), dtype=np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    lum = 1 + 0.04 * coarse + 0.015 * fine
    elevation = math.radians(rng.uniform(45, 75))
    azimuth = rng.uniform(0, 2 * math.pi)
    ce = math.cos(elevation)
    lx, ly, lz = ce * math.cos(azimuth), ce * math.sin(azimuth), math.sin(elevation)
    # Shadows: each footprint shifted away from the light by a fraction of its height, blurred.
    reach = 0.4 / math.tan(elevation)
    shifts = [(int(round(-lx / ce * reach * float(o.height.max()) / px_m)),
               int(round(-ly / ce * reach * float(o.height.max()) / px_m))) for o in objects]
    margin = max(max(abs(dx), abs(dy)) for dx, dy in shifts) + 14
    win = _window(objects, (h, w), margin)
    wy, wx = win[0].start, win[1].start
    shadow = np.zeros((win[0].stop - wy, win[1].stop - wx), np.float32)
    for o, (dx, dy) in zip(objects, shifts):
        y0, x0 = o.y0 + dy - wy, o.x0 + dx - wx
        ys = slice(max(y0, 0), min(y0 + o.mask.shape[0], shadow.shape[0]))
        xs = slice(max(x0, 0), min(x0 + o.mask.shape[1], shadow.shape[1]))
        sub = o.mask[ys.start - y0:ys.stop - y0, xs.start - x0:xs.stop - x0]
        shadow[ys, xs] = np.maximum(shadow[ys, xs], sub)
    lum[win] *= 1 - 0.35 * cv2.GaussianBlur(shadow, (0, 0), 4)
    h_px = cv2.GaussianBlur(height[win], (5, 5), 1.0) / np.float32(px_m)
    gx = cv2.Sobel(h_px, cv2.CV_32F, 1, 0, ksize=3) / 8
    gy = cv2.Sobel(h_px, cv2.CV_32F, 0, 1, ksize=3) / 8
    lambert = (lz - gx * lx - gy * ly) / np.sqrt(gx * gx + gy * gy + 1) / lz
    shade = np.clip(0.35 + 0.65 * lambert, 0.15, 1.35)
    noise = rng.standard_normal((h, w), dtype=np.float32) * np.float32(0.01)
    lum += noise
    # Table colour times brightness, rounded and saturated to uint8 by OpenCV (much faster than numpy here).
    image = cv2.merge([cv2.convertScaleAbs(lum, alpha=255 * float(v)) for v in base])
    lab = labels[win]
    on = lab > 0
    colours = np.stack([o.colour for o in objects]).astype(np.float32) * 255
    pixels = colours[lab[on] - 1] * (shade[on] + noise[win][on])[:, None]
    image[win][on] = np.clip(pixels + 0.5, 0, 255).astype(np.uint8)
    return image


def render_scene(rng: np.random.Generator, *, multi: bool = False, config: SceneConfig | None = None) -> SyntheticScene:
    """One random table-top scene with its grasp labels, drawn from `rng`.

    Single mode: one object whose centre is within config.single_offset_px of the image centre. Multi mode:
    config.multi_objects objects (fewer only if they cannot be placed) with footprints config.min_gap_px
    apart, inside the central config.central_region_px square. Every object has at least one positive
    grasp; objects that would have none are redrawn (single) or left out (multi).
    """
    cfg = config or SceneConfig()
    table, px_m = _table(rng, cfg)
    for _ in range(100):
        objects = (_layout_multi if multi else _layout_single)(rng, cfg, px_m)
        objects, labels, height, per_object = _scene_grasps(objects, cfg)
        if objects and (not multi or len(objects) >= cfg.multi_objects[0]):
            break
    else:  # pragma: no cover - needs a config where no object is graspable
        raise RuntimeError("render_scene: could not make a graspable scene in 100 tries; "
                           "check SceneConfig (max_opening_px against the object sizes)")
    rectangles, negatives, ids = assemble(per_object, cfg)
    depth = _depth_image(rng, cfg, table, height, objects)
    rgb = _rgb_image(rng, cfg, labels, height, objects, px_m)
    return SyntheticScene(rgb=rgb, depth=depth, rectangles=rectangles, negatives=negatives, object_ids=ids,
                          labels=labels, table_depth=table, families=tuple(o.family for o in objects))
