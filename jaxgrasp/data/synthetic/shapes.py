"""Object shapes of the synthetic scenes: one builder per family, a footprint (a bool mask in a local crop)
and a height profile above the table, seen top-down (orthographic).

Flat tops: 'box', 'cylinder_standing', 'l_shape', 't_shape', 'convex_polygon', 'nonconvex_polygon' (polygons
extruded to a height). Curved tops: 'cylinder_lying' (r + sqrt(r^2 - u^2) across the axis) and 'ellipsoid'
(a resting ellipsoid). A new family is one more builder in `BUILDERS`.

Every builder draws from the generator in a fixed order, after the orientation and before the colour, so
that a scene depends only on its generator's seed.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np


@dataclasses.dataclass
class SceneObject:
    family: str
    mask: np.ndarray  # (h, w) bool footprint in a local crop
    height: np.ndarray  # (h, w) float32 metres above the table (0 off the footprint)
    colour: np.ndarray  # (3,) float32 RGB in [0, 1]
    x0: int = 0  # crop's top-left corner in the image
    y0: int = 0


def crop_grid(radius: float):
    """Square crop just large enough for a shape of this bounding radius; pixel-centre coordinates about its
    centre."""
    half = int(math.ceil(radius)) + 2
    coords = np.arange(-half, half + 1, dtype=np.float32)
    return 2 * half + 1, half, coords[None, :], coords[:, None]


def polygon_mask(points: np.ndarray, phi: float) -> tuple[np.ndarray, int]:
    """Footprint of a polygon (K, 2) given about its reference point, rotated by phi, in a crop."""
    c, s = math.cos(phi), math.sin(phi)
    rotated = points @ np.array([[c, s], [-s, c]], dtype=np.float64)
    size, half, _, _ = crop_grid(float(np.abs(rotated).max()))
    mask = np.zeros((size, size), np.uint8)
    fixed = np.round((rotated + half) * 256).astype(np.int32)
    cv2.fillPoly(mask, [fixed], 1, lineType=cv2.LINE_8, shift=8)
    return mask.astype(bool), size


def rect_points(length: float, width: float, du: float = 0.0, dv: float = 0.0) -> np.ndarray:
    u, v = length / 2, width / 2
    return np.array([[du - u, dv - v], [du + u, dv - v], [du + u, dv + v], [du - u, dv + v]])


def union_polygons(polys: list[np.ndarray], phi: float) -> np.ndarray:
    masks = [polygon_mask(p, phi) for p in polys]
    size = max(m[1] for m in masks)
    out = np.zeros((size, size), bool)
    for m, s in masks:
        o = (size - s) // 2
        out[o:o + s, o:o + s] |= m
    return out


class Size:
    """An object's sizes: pixels drawn uniformly from [lo, hi] times `scale` (smaller objects in multi mode)."""

    def __init__(self, rng: np.random.Generator, scale: float):
        self.rng, self.scale = rng, scale

    def __call__(self, lo: float, hi: float) -> float:
        return self.rng.uniform(lo * self.scale, hi * self.scale)


# Each builder: (rng, phi, size, px_m) -> (footprint, height), the height an (h, w) map in metres or the
# height of a flat top.

def _box(rng, phi, size: Size, px_m):
    short = size(20, 70)
    long_ = min(short * rng.uniform(1.0, 3.0), size.scale * 150)
    return polygon_mask(rect_points(long_, short), phi)[0], rng.uniform(0.01, 0.08)


def _cylinder_standing(rng, phi, size: Size, px_m):
    r = size(12, 40)
    _, _, x, y = crop_grid(r)
    return x * x + y * y <= r * r, rng.uniform(0.03, 0.12)


def _cylinder_lying(rng, phi, size: Size, px_m):
    r = size(9, 30)
    length = size(45, 150)
    mask = polygon_mask(rect_points(length, 2 * r), phi)[0]
    _, _, x, y = crop_grid((mask.shape[0] - 5) / 2)
    u = -x * math.sin(phi) + y * math.cos(phi)  # across the axis
    return mask, r * px_m * (1 + np.sqrt(np.clip(1 - (u / r) ** 2, 0, 1)))


def _ellipsoid(rng, phi, size: Size, px_m):
    b = size(14, 35)
    a = min(b * rng.uniform(1.0, 2.2), size.scale * 70)
    c = b * px_m * rng.uniform(0.5, 1.0)
    _, _, x, y = crop_grid(a)
    cu, su = math.cos(phi), math.sin(phi)
    u, v = x * cu + y * su, -x * su + y * cu
    q = 1 - (u / a) ** 2 - (v / b) ** 2
    return q >= 0, c * (1 + np.sqrt(np.clip(q, 0, 1)))


def _two_bars(middle: bool):
    """An L (the second bar hangs off one end of the first) or a T (off its middle)."""

    def build(rng, phi, size: Size, px_m):
        t1, t2 = size(16, 40), size(16, 40)
        l1, l2 = size(50, 120), size(40, 100)
        bar = rect_points(l1, t1)
        stem = rect_points(t2, l2, du=0.0 if middle else -l1 / 2 + t2 / 2, dv=l2 / 2 - t1 / 2)
        centre = np.concatenate([bar, stem]).mean(axis=0)
        return union_polygons([bar - centre, stem - centre], phi), rng.uniform(0.01, 0.05)

    return build


def _convex_polygon(rng, phi, size: Size, px_m):
    n = int(rng.integers(4, 9))
    radius = size(28, 60)
    angles = np.arange(n) * 2 * math.pi / n + rng.uniform(-0.3, 0.3, n) * 2 * math.pi / n
    radii = radius * rng.uniform(0.75, 1.0, n)
    points = np.stack([radii * np.cos(angles), radii * np.sin(angles) * rng.uniform(0.6, 1.0)], axis=1)
    hull = cv2.convexHull(points.astype(np.float32))[:, 0].astype(np.float64)
    return polygon_mask(hull - hull.mean(axis=0), phi)[0], rng.uniform(0.01, 0.06)


def _nonconvex_polygon(rng, phi, size: Size, px_m):
    n = 48
    radius = size(30, 62)
    angles = np.arange(n) * 2 * math.pi / n
    profile = np.ones(n)
    # Low harmonics: bean, kidney and three-lobed shapes with graspable waists; a third harmonic of amplitude
    # above 1/8 makes the outline concave somewhere.
    for k, amplitude in ((2, rng.uniform(0.05, 0.3)), (3, rng.uniform(0.2, 0.35))):
        profile += amplitude * np.cos(k * angles + rng.uniform(0, 2 * math.pi))
    radii = radius * profile / profile.max()
    points = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
    return polygon_mask(points, phi)[0], rng.uniform(0.01, 0.06)


BUILDERS = {
    "box": _box,
    "cylinder_standing": _cylinder_standing,
    "cylinder_lying": _cylinder_lying,
    "ellipsoid": _ellipsoid,
    "l_shape": _two_bars(middle=False),
    "t_shape": _two_bars(middle=True),
    "convex_polygon": _convex_polygon,
    "nonconvex_polygon": _nonconvex_polygon,
}
FAMILIES = tuple(BUILDERS)


def make_object(rng: np.random.Generator, family: str, scale: float, px_m: float) -> SceneObject:
    """One object of `family` with random size, orientation, height and colour; `px_m` is metres per pixel."""
    if family not in BUILDERS:
        raise ValueError(f"unknown object family {family!r}; expected one of {FAMILIES}")
    phi = rng.uniform(0, math.pi)
    mask, height = BUILDERS[family](rng, phi, Size(rng, scale), px_m)
    height = np.where(mask, height, 0.0).astype(np.float32)
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(70, 255), rng.uniform(60, 240)]]], np.uint8)
    colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255
    return SceneObject(family, np.ascontiguousarray(mask), height, colour)
