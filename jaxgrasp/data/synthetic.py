"""Synthetic table-top grasp data in the Cornell layout: scene rendering, geometric grasp labels, the data set
writer and its cache metadata.

No grasp data set can be downloaded here, so this module makes one. A scene is a tilted table plane about
0.6-0.7 m from the camera with one object (single mode) or 3-6 non-overlapping objects (multi mode), each a
2-D footprint in image space with a height profile (orthographic top-down view):

- flat tops: 'box', 'cylinder_standing', 'l_shape', 't_shape', 'convex_polygon', 'nonconvex_polygon'
  (polygons extruded to a height);
- curved tops: 'cylinder_lying' (r + sqrt(r^2 - u^2) across the axis) and 'ellipsoid' (a resting ellipsoid).

depth = table(x, y) - height(x, y) + sensor noise, quantised like a structured-light sensor; RGB is the object
colour shaded by the height gradient over a textured table with soft shadows.

Grasp labels come from the footprint geometry alone (see `_probe`): a rectangle is positive when, over the
jaw, the object's extent along the closing direction is contiguous through the centre, narrower than the
gripper's maximum opening, bounded by two nearly parallel faces square to the closing direction (antipodal),
and leaves room for the fingers; its opening width is that extent plus a fixed margin and its jaw size is
fixed. Candidate centres cover each object's footprint and principal axes, angles are refined to the contact
faces, and a spread-out subset is kept per object. Negatives (cneg.txt) are the same centres rotated to an
ungraspable angle, or with an opening narrower than the object.

On disk (`generate_dataset`): exactly the Cornell layout, sample i being `pcd{100 + i:04d}` in the folder
`{(100 + i) // 100:02d}` (so samples 0-99 are 01/pcd0100..pcd0199, as in the real set), written by
`jaxgrasp.data.cornell.write_cornell_sample` (RGB PNG, float32 LZW TIFF depth in metres, cpos.txt, cneg.txt,
and cpos_ids.txt in multi mode), plus `metadata.json` describing how the set was made.

Sample i depends only on (seed, i) through `np.random.default_rng([seed, i])`, so any subset regenerates
identically and the number of worker processes does not change the output.
"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing
import os
import time

import cv2
import numpy as np

from jaxgrasp.data.cornell import write_cornell_sample
from jaxgrasp.data.sample import GraspSample
from jaxgrasp.grasp import Grasp, grasps_to_rectangles

GENERATOR_VERSION = 1
METADATA_FILE = "metadata.json"
FIRST_NUMBER = 100  # Cornell's first sample is pcd0100 in folder 01
FAMILIES = ("box", "cylinder_standing", "cylinder_lying", "ellipsoid", "l_shape", "t_shape",
            "convex_polygon", "nonconvex_polygon")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Everything that shapes a scene and its labels; stored in metadata.json so a cache can tell staleness.

    Lengths in pixels at 640x480 unless named _m (metres). With the default focal length a pixel is about
    1.1 mm on the table, so the default objects are 2-15 cm across.
    """

    image_height: int = 480
    image_width: int = 640
    table_depth_m: tuple[float, float] = (0.60, 0.70)
    table_tilt_deg: float = 4.0  # largest tilt of the table plane
    focal_px: float = 575.0  # Kinect-like; metres per pixel = depth / focal (used for curved profiles)
    depth_noise_m: tuple[float, float] = (0.0005, 0.0015)  # per-image range of the per-pixel noise sigma
    depth_bump_m: float = 0.0008  # low-frequency depth error (sigma)
    depth_quantum_m: float = 0.001  # depth is rounded to this step like a Kinect at 0.65 m (0: off); shrinks the TIFF
    families: tuple[str, ...] = FAMILIES
    single_offset_px: float = 100.0  # single mode: object centre within this of the image centre
    central_region_px: int = 300  # objects are kept inside the central region of this size when they fit
    multi_objects: tuple[int, int] = (3, 6)
    multi_size_scale: float = 0.8  # objects are smaller in multi mode so that several fit the region
    min_gap_px: int = 6  # multi mode: free space between object footprints
    jaw_px: float = 20.0  # jaw size of every rectangle
    max_opening_px: float = 100.0  # widest object extent a grasp may span
    min_chord_px: float = 8.0
    margin_px: float = 16.0  # opening width = object extent + margin
    finger_px: float = 4.0  # finger thickness that must fit beside the object
    antipodal_tol_deg: float = 20.0  # largest angle between the two contact faces
    square_tol_deg: float = 6.0  # largest tilt of the contact faces from the jaw, after refinement
    contact_residual_px: float = 2.5  # largest deviation of a contact face from a straight line
    grasps_per_object: int = 16
    negatives_per_object: int = 6
    grasp_spacing_px: float = 7.0  # kept grasps differ by at least this (30 degrees count as 10 px)

    def __post_init__(self):
        unknown = sorted(set(self.families) - set(FAMILIES))
        if unknown or not self.families:
            raise ValueError(f"SceneConfig.families: unknown or empty {unknown or self.families}; "
                             f"expected a non-empty subset of {FAMILIES}")
        lo, hi = self.multi_objects
        if not 1 <= lo <= hi:
            raise ValueError(f"SceneConfig.multi_objects: expected 1 <= min <= max, got {self.multi_objects}")

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}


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

    @property
    def num_objects(self) -> int:
        return len(self.families)

    def to_sample(self, name: str = "synthetic") -> GraspSample:
        """The scene as a `GraspSample` (what CornellReader returns for it, except that object_ids are kept in
        single mode too, where the writer leaves them out)."""
        return GraspSample(name=name, rectangles=self.rectangles, rgb=self.rgb, depth=self.depth,
                           object_ids=self.object_ids, negatives=self.negatives)


# ------------------------------------------------------------------------------------------- objects


@dataclasses.dataclass
class _Object:
    family: str
    mask: np.ndarray  # (h, w) bool footprint in a local crop
    height: np.ndarray  # (h, w) float32 metres above the table (0 off the footprint)
    colour: np.ndarray  # (3,) float32 RGB in [0, 1]
    x0: int = 0  # crop's top-left corner in the image
    y0: int = 0


def _crop_grid(radius: float):
    """Square crop just large enough for a shape of this bounding radius; pixel-centre coordinates about its
    centre."""
    half = int(math.ceil(radius)) + 2
    coords = np.arange(-half, half + 1, dtype=np.float32)
    return 2 * half + 1, half, coords[None, :], coords[:, None]


def _polygon_mask(points: np.ndarray, phi: float) -> tuple[np.ndarray, int]:
    """Footprint of a polygon (K, 2) given about its reference point, rotated by phi, in a crop."""
    c, s = math.cos(phi), math.sin(phi)
    rotated = points @ np.array([[c, s], [-s, c]], dtype=np.float64)
    size, half, _, _ = _crop_grid(float(np.abs(rotated).max()))
    mask = np.zeros((size, size), np.uint8)
    fixed = np.round((rotated + half) * 256).astype(np.int32)
    cv2.fillPoly(mask, [fixed], 1, lineType=cv2.LINE_8, shift=8)
    return mask.astype(bool), size


def _rect_points(length: float, width: float, du: float = 0.0, dv: float = 0.0) -> np.ndarray:
    u, v = length / 2, width / 2
    return np.array([[du - u, dv - v], [du + u, dv - v], [du + u, dv + v], [du - u, dv + v]])


def _union_polygons(polys: list[np.ndarray], phi: float) -> np.ndarray:
    masks = [_polygon_mask(p, phi) for p in polys]
    size = max(m[1] for m in masks)
    out = np.zeros((size, size), bool)
    for m, s in masks:
        o = (size - s) // 2
        out[o:o + s, o:o + s] |= m
    return out


def _make_object(rng: np.random.Generator, family: str, scale: float, px_m: float) -> _Object:
    """One object of `family` with random size, orientation, height and colour; `px_m` is metres per pixel."""
    phi = rng.uniform(0, math.pi)

    def uniform(lo, hi):  # a size in pixels, scaled for the mode
        return rng.uniform(lo * scale, hi * scale)

    height = None
    if family == "box":
        short = uniform(20, 70)
        long_ = min(short * rng.uniform(1.0, 3.0), 150 * scale)
        mask = _polygon_mask(_rect_points(long_, short), phi)[0]
        top = rng.uniform(0.01, 0.08)
    elif family == "cylinder_standing":
        r = uniform(12, 40)
        size, half, x, y = _crop_grid(r)
        mask = x * x + y * y <= r * r
        top = rng.uniform(0.03, 0.12)
    elif family == "cylinder_lying":
        r = uniform(9, 30)
        length = uniform(45, 150)
        mask = _polygon_mask(_rect_points(length, 2 * r), phi)[0]
        size, half, x, y = _crop_grid((mask.shape[0] - 5) / 2)
        u = -x * math.sin(phi) + y * math.cos(phi)  # across the axis
        height = r * px_m * (1 + np.sqrt(np.clip(1 - (u / r) ** 2, 0, 1)))
    elif family == "ellipsoid":
        b = uniform(14, 35)
        a = min(b * rng.uniform(1.0, 2.2), 70 * scale)
        c = b * px_m * rng.uniform(0.5, 1.0)
        size, half, x, y = _crop_grid(a)
        cu, su = math.cos(phi), math.sin(phi)
        u, v = x * cu + y * su, -x * su + y * cu
        q = 1 - (u / a) ** 2 - (v / b) ** 2
        mask = q >= 0
        height = c * (1 + np.sqrt(np.clip(q, 0, 1)))
    elif family in ("l_shape", "t_shape"):
        t1, t2 = uniform(16, 40), uniform(16, 40)
        l1, l2 = uniform(50, 120), uniform(40, 100)
        bar = _rect_points(l1, t1)
        if family == "l_shape":  # second bar hangs off one end of the first
            stem = _rect_points(t2, l2, du=-l1 / 2 + t2 / 2, dv=l2 / 2 - t1 / 2)
        else:  # second bar hangs off the middle
            stem = _rect_points(t2, l2, dv=l2 / 2 - t1 / 2)
        centre = np.concatenate([bar, stem]).mean(axis=0)
        mask = _union_polygons([bar - centre, stem - centre], phi)
        top = rng.uniform(0.01, 0.05)
    elif family == "convex_polygon":
        n = int(rng.integers(4, 9))
        radius = uniform(28, 60)
        angles = np.arange(n) * 2 * math.pi / n + rng.uniform(-0.3, 0.3, n) * 2 * math.pi / n
        radii = radius * rng.uniform(0.75, 1.0, n)
        points = np.stack([radii * np.cos(angles), radii * np.sin(angles) * rng.uniform(0.6, 1.0)], axis=1)
        hull = cv2.convexHull(points.astype(np.float32))[:, 0].astype(np.float64)
        mask = _polygon_mask(hull - hull.mean(axis=0), phi)[0]
        top = rng.uniform(0.01, 0.06)
    elif family == "nonconvex_polygon":
        n = 48
        radius = uniform(30, 62)
        angles = np.arange(n) * 2 * math.pi / n
        profile = np.ones(n)
        # Low harmonics: bean, kidney and three-lobed shapes with graspable waists; a third harmonic of
        # amplitude above 1/8 makes the outline concave somewhere.
        for k, amplitude in ((2, rng.uniform(0.05, 0.3)), (3, rng.uniform(0.2, 0.35))):
            profile += amplitude * np.cos(k * angles + rng.uniform(0, 2 * math.pi))
        radii = radius * profile / profile.max()
        points = np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)
        mask = _polygon_mask(points, phi)[0]
        top = rng.uniform(0.01, 0.06)
    else:  # pragma: no cover - SceneConfig validates families
        raise ValueError(f"unknown object family {family!r}; expected one of {FAMILIES}")
    if height is None:
        height = np.where(mask, top, 0.0)
    height = np.where(mask, height, 0.0).astype(np.float32)
    hsv = np.array([[[rng.uniform(0, 180), rng.uniform(70, 255), rng.uniform(60, 240)]]], np.uint8)
    colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float32) / 255
    return _Object(family, np.ascontiguousarray(mask), height, colour)


# ------------------------------------------------------------------------------------------- grasps


@dataclasses.dataclass
class _ProbeResult:
    valid: np.ndarray  # (K,) bool: a positive grasp under the strict rules
    loose: np.ndarray  # (K,) bool: passes the looser first-pass rules (angle still to be refined)
    chord: np.ndarray  # (K,) object extent across the jaws, px
    mid: np.ndarray  # (K,) offset of the extent's middle from the centre along the closing direction
    slope: np.ndarray  # (K,) mean tilt (tan) of the two contact faces relative to the jaw
    cost: np.ndarray  # (K,) how far from ideal (smaller is better)


class _Padded:
    """A scene's label image with a zero border wide enough for any probe, flattened for fast gathers."""

    def __init__(self, labels: np.ndarray, cfg: SceneConfig):
        self.reach = int(math.ceil(cfg.max_opening_px + cfg.margin_px / 2 + cfg.finger_px)) + 2
        self.pad = self.reach + int(math.ceil(cfg.jaw_px)) + 2
        padded = np.pad(labels, self.pad)
        self.width = padded.shape[1]
        self.flat = padded.ravel()


def _probe(scene: _Padded, obj: int, cx, cy, theta, cfg: SceneConfig, reach: int | None = None) -> _ProbeResult:
    """Test K candidate grasps (centre cx, cy, closing angle theta) on object index `obj` of a label image.

    The jaw is sampled as 7 lines across the closing direction d = (cos theta, -sin theta), at offsets
    t in [-jaw/2, jaw/2] along n = (sin theta, cos theta), each sampled every pixel along d. On each line
    the object's run through the centre gives the left/right contact; the central lines must lie on the
    object. A grasp is valid when the contacts over all lines span less than the maximum opening, the two
    contact faces are straight, square to d and nearly parallel, and nothing (this object elsewhere, or
    another object) lies where the fingers go: between the contacts widened by margin/2 + finger, outside
    each line's run. `reach` (default: the full maximum opening plus finger room, either side of the centre)
    shortens the sampled lines for the first, coarse pass, where only well-centred candidates matter.
    """
    cx, cy, theta = (np.asarray(v, dtype=np.float32) for v in (cx, cy, theta))
    reach = scene.reach if reach is None else min(int(reach), scene.reach)
    s = np.arange(-reach, reach + 1, dtype=np.float32)
    t = np.linspace(-cfg.jaw_px / 2, cfg.jaw_px / 2, 7, dtype=np.float32)
    c, sn = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    x = (cx[:, None, None] + scene.pad + 0.5) + s * c + t[:, None] * sn
    y = (cy[:, None, None] + scene.pad + 0.5) - s * sn + t[:, None] * c
    index = y.astype(np.int32) * scene.width + x.astype(np.int32)  # floor(v + 0.5): nearest pixel
    lab = scene.flat[index]
    own = lab == obj + 1
    occupied = lab != 0

    m = reach
    hit = own[..., m]  # (K, 7): line's centre point on the object
    left_part = own[..., m::-1]
    right_part = own[..., m:]
    fl = np.argmin(left_part, axis=-1)  # first pixel off the object going left (0 if the centre is off)
    fr = np.argmin(right_part, axis=-1)
    open_l = np.take_along_axis(left_part, fl[..., None], -1)[..., 0]  # run reaches the window edge
    open_r = np.take_along_axis(right_part, fr[..., None], -1)[..., 0]
    s_left = (1 - fl).astype(np.float32)  # leftmost run pixel, s <= 0
    s_right = (fr - 1).astype(np.float32)

    central = np.abs(t) <= cfg.jaw_px / 3 + 1e-3  # the middle 5 of the 7 lines
    on_object = hit[:, central].all(axis=1)
    closed = ~(hit & (open_l | open_r)).any(axis=1)
    big = np.float32(1e6)
    a = np.where(hit, s_left, big).min(axis=1)
    b = np.where(hit, s_right, -big).max(axis=1)
    chord = b - a + 1

    wgt = hit.astype(np.float32)
    n_hit = np.maximum(wgt.sum(axis=1), 1)
    tm = (wgt * t).sum(axis=1) / n_hit
    dt = (t - tm[:, None]) * wgt
    var = np.maximum((dt * dt).sum(axis=1), 1e-6)

    def fit(side):
        mean = (wgt * side).sum(axis=1) / n_hit
        k = (dt * (side - mean[:, None])).sum(axis=1) / var
        resid = np.abs(side - mean[:, None] - k[:, None] * (t - tm[:, None])) * wgt
        return k, resid.max(axis=1)

    k_l, r_l = fit(np.where(hit, s_left, 0))
    k_r, r_r = fit(np.where(hit, s_right, 0))
    slope = (k_l + k_r) / 2
    spread = np.abs(k_l - k_r)
    resid = np.maximum(r_l, r_r)

    # Finger room: on every line, the only occupied pixels within [a - gap, b + gap] are that line's run.
    gap = cfg.margin_px / 2 + cfg.finger_px
    ok = on_object & closed
    lo = np.clip(np.where(ok, np.floor(a - gap), 0) + m, 0, 2 * m).astype(np.int64)
    hi = np.clip(np.where(ok, np.ceil(b + gap), 0) + m, 0, 2 * m).astype(np.int64)
    cum = np.cumsum(occupied, axis=-1, dtype=np.int16)  # cum[..., i]: occupied pixels in [0, i]

    def at(i):
        return np.take_along_axis(cum, np.broadcast_to(i[:, None, None], hit.shape + (1,)), -1)[..., 0]

    in_zone = at(hi) - np.where(lo[:, None] > 0, at(np.maximum(lo - 1, 0)), 0)
    run = np.where(hit, s_right - s_left + 1, 0)
    blocked = (in_zone > run).any(axis=1)

    base = ok & (chord >= cfg.min_chord_px) & (chord <= cfg.max_opening_px) & ~blocked
    tan_sq = math.tan(math.radians(cfg.square_tol_deg))
    tan_ap = math.tan(math.radians(cfg.antipodal_tol_deg))
    valid = base & (np.abs(slope) <= tan_sq) & (spread <= tan_ap) & (resid <= cfg.contact_residual_px)
    loose = base & (np.abs(slope) <= math.tan(math.radians(12.0))) & (spread <= 2 * tan_ap) & (
        resid <= 2 * cfg.contact_residual_px)
    cost = np.abs(slope) + spread + resid / 10
    return _ProbeResult(valid, loose, chord, (a + b) / 2, slope, cost)


def _candidate_centres(mask: np.ndarray, x0: int, y0: int, spacing: float) -> np.ndarray:
    """(K, 2) image (x, y) of candidate centres on a footprint: a grid over the eroded footprint, the centroid,
    and points along both principal axes."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    if not inner.any():
        inner = mask
    ys, xs = np.nonzero(inner)
    step = max(int(round(spacing)), 1)
    while True:
        on_grid = ((xs + x0) % step == 0) & ((ys + y0) % step == 0)
        if on_grid.sum() <= 40:
            break
        step += 1
    pts = [np.stack([xs[on_grid], ys[on_grid]], axis=1).astype(np.float64)]
    centroid = np.array([xs.mean(), ys.mean()])
    cov = np.cov(np.stack([xs, ys]).astype(np.float64)) if len(xs) > 2 else np.eye(2)
    _, vecs = np.linalg.eigh(cov)
    extent = math.hypot(*mask.shape) / 2
    offsets = np.arange(-extent, extent + 1e-9, spacing)
    for axis in vecs.T:
        pts.append(centroid + offsets[:, None] * axis)
    pts = np.concatenate([centroid[None], *pts])
    ix, iy = np.rint(pts[:, 0]).astype(int), np.rint(pts[:, 1]).astype(int)
    ok = (ix >= 0) & (ix < mask.shape[1]) & (iy >= 0) & (iy < mask.shape[0])
    ok[ok] = inner[iy[ok], ix[ok]]
    return pts[ok] + np.array([x0, y0], dtype=np.float64)


def _object_grasps(scene: _Padded, obj: int, mask: np.ndarray, x0: int, y0: int, cfg: SceneConfig):
    """(positives (P, 4) x y theta width, negatives (Q, 4)) of object index `obj`, whose footprint is `mask`
    with its top-left corner at image pixel (x0, y0)."""
    centres = _candidate_centres(mask, x0, y0, cfg.grasp_spacing_px)
    angles = np.arange(12) * (math.pi / 12) - math.pi / 2  # 15 degrees apart; refined below
    cx = np.repeat(centres[:, 0], len(angles))
    cy = np.repeat(centres[:, 1], len(angles))
    th = np.tile(angles, len(centres))
    # Coarse pass: lines long enough for candidates within ~15 px of their chord's middle.
    short = int(math.ceil(cfg.max_opening_px / 2 + cfg.margin_px / 2 + cfg.finger_px)) + 16
    first = _probe(scene, obj, cx, cy, th, cfg, reach=short)
    keep = first.loose
    if not keep.any():
        return np.zeros((0, 4)), np.zeros((0, 4))
    # Refine the angle to square the jaw to the contact faces, then centre the jaws on the object's extent.
    cx, cy = cx[keep], cy[keep]
    th = th[keep] + np.arctan(first.slope[keep])
    second = _probe(scene, obj, cx, cy, th, cfg)
    cx = cx + second.mid * np.cos(th)
    cy = cy - second.mid * np.sin(th)
    final = _probe(scene, obj, cx, cy, th, cfg)
    ok = final.valid & second.loose
    if not ok.any():
        return np.zeros((0, 4)), np.zeros((0, 4))
    cand = np.stack([cx[ok], cy[ok], th[ok], final.chord[ok] + cfg.margin_px], axis=1).astype(np.float64)
    cand[:, 2] = np.mod(cand[:, 2] + math.pi / 2, math.pi) - math.pi / 2
    chosen = _spread_out(cand, final.cost[ok], cfg)
    positives = cand[chosen]
    return positives, _negatives(scene, obj, positives, cfg)


def _spread_out(cand: np.ndarray, cost: np.ndarray, cfg: SceneConfig) -> np.ndarray:
    """Indices of up to grasps_per_object candidates, greedily farthest apart in (x, y, angle); starts from
    the most ideal one and stops once every other candidate is within grasp_spacing_px of a kept one."""
    per_radian = 10.0 / (math.pi / 6)
    first = int(np.argmin(cost))
    chosen = [first]
    dist = np.full(len(cand), np.inf)
    while len(chosen) < cfg.grasps_per_object:
        last = cand[chosen[-1]]
        dth = np.abs(np.mod(cand[:, 2] - last[2] + math.pi / 2, math.pi) - math.pi / 2)
        d = np.sqrt((cand[:, 0] - last[0]) ** 2 + (cand[:, 1] - last[1]) ** 2 + (per_radian * dth) ** 2)
        dist = np.minimum(dist, d)
        nxt = int(np.argmax(dist))
        if dist[nxt] < cfg.grasp_spacing_px:
            break
        chosen.append(nxt)
    return np.array(chosen)


def _negatives(scene: _Padded, obj: int, positives: np.ndarray, cfg: SceneConfig) -> np.ndarray:
    """Up to negatives_per_object bad grasps at the positives' centres: rotated 90 (or 45) degrees where that
    is not graspable, and openings half as wide as the object."""
    out = []
    if not len(positives):
        return np.zeros((0, 4))
    for turn in (math.pi / 2, math.pi / 4):
        rotated = _probe(scene, obj, positives[:, 0], positives[:, 1], positives[:, 2] + turn, cfg)
        for p, bad in zip(positives, ~rotated.valid):
            if bad:
                out.append((p[0], p[1], p[2] + turn, p[3]))
    narrow = [(p[0], p[1], p[2], max((p[3] - cfg.margin_px) / 2, 4.0)) for p in positives]
    # Interleave the kinds so that a short list still holds both.
    mixed = [g for pair in zip(out, narrow) for g in pair] + out[len(narrow):] + narrow[len(out):]
    neg = np.array(mixed[: cfg.negatives_per_object], dtype=np.float64).reshape(-1, 4)
    neg[:, 2] = np.mod(neg[:, 2] + math.pi / 2, math.pi) - math.pi / 2
    return neg


def _rectangles(rows: np.ndarray, jaw: float) -> np.ndarray:
    return grasps_to_rectangles([Grasp(x, y, a, w, jaw) for x, y, a, w in rows])


# ------------------------------------------------------------------------------------------- scenes


def _paste(labels: np.ndarray, height: np.ndarray, k: int, o: _Object) -> None:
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
    o = _make_object(rng, family, 1.0, px_m)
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
        o = _make_object(rng, _draw_family(rng, cfg), cfg.multi_size_scale, px_m)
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
        padded = _Padded(labels, cfg)
        per_object = [_object_grasps(padded, k, o.mask, o.x0, o.y0, cfg) for k, o in enumerate(objects)]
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
    rectangles, negatives, ids = _assemble(per_object, cfg)
    depth = _depth_image(rng, cfg, table, height, objects)
    rgb = _rgb_image(rng, cfg, labels, height, objects, px_m)
    return SyntheticScene(rgb=rgb, depth=depth, rectangles=rectangles, negatives=negatives, object_ids=ids,
                          labels=labels, table_depth=table, families=tuple(o.family for o in objects))


def _assemble(per_object, cfg: SceneConfig):
    positives = [p for p, _ in per_object]
    negatives = np.concatenate([np.zeros((0, 4))] + [n for _, n in per_object])
    ids = np.concatenate([np.zeros(0, np.int64)] + [np.full(len(p), k, np.int64) for k, p in enumerate(positives)])
    return (_rectangles(np.concatenate([np.zeros((0, 4))] + positives), cfg.jaw_px),
            _rectangles(negatives, cfg.jaw_px), ids)


def label_grasps(labels: np.ndarray, *, config: SceneConfig | None = None):
    """Geometric grasp labels of any object label image (H, W) ints, 0 = background, k + 1 = object k:
    (positives (N, 4, 2), negatives (M, 4, 2), object_ids (N,) int64), by the rules render_scene uses.
    Objects may have no positive (e.g. wider than config.max_opening_px everywhere)."""
    labels = np.asarray(labels)
    if labels.ndim != 2 or not np.issubdtype(labels.dtype, np.integer) or (labels.size and labels.min() < 0):
        raise ValueError(f"labels must be an (H, W) non-negative integer image, got {labels.shape} {labels.dtype}")
    cfg = config or SceneConfig()
    padded = _Padded(labels.astype(np.int16), cfg)
    per_object = []
    for k in range(int(labels.max()) if labels.size else 0):
        ys, xs = np.nonzero(labels == k + 1)
        if not len(ys):
            per_object.append((np.zeros((0, 4)), np.zeros((0, 4))))
            continue
        y0, x0 = int(ys.min()), int(xs.min())
        mask = labels[y0:ys.max() + 1, x0:xs.max() + 1] == k + 1
        per_object.append(_object_grasps(padded, k, mask, x0, y0, cfg))
    return _assemble(per_object, cfg)


# ------------------------------------------------------------------------------------------- data sets


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of sample `index` of the data set with `seed`: depends on nothing else."""
    if int(seed) != seed or seed < 0 or int(index) != index or index < 0:
        raise ValueError(f"seed and index must be non-negative integers, got seed={seed!r}, index={index!r}")
    return np.random.default_rng([int(seed), int(index)])


def generate_sample(seed: int, index: int, *, multi: bool = False, config: SceneConfig | None = None) -> SyntheticScene:
    """Sample `index` of the data set (seed, multi, config), exactly as generate_dataset writes it."""
    return render_scene(sample_rng(seed, index), multi=multi, config=config)


def sample_location(out_dir: str | os.PathLike, index: int) -> tuple[str, int]:
    """(folder, file number) of sample `index`: Cornell numbering, pcd0100 in 01 for index 0."""
    number = FIRST_NUMBER + int(index)
    return os.path.join(os.fspath(out_dir), f"{number // 100:02d}"), number


def dataset_metadata(count: int, seed: int, *, multi: bool, config: SceneConfig | None = None) -> dict:
    """What metadata.json holds for these arguments (compare with `dataset_is_current`)."""
    cfg = config or SceneConfig()
    return {
        "generator": "jaxgrasp.data.synthetic",
        "version": GENERATOR_VERSION,
        "seed": int(seed),
        "count": int(count),
        "mode": "multi" if multi else "single",
        "layout": "cornell: sample i is pcd{100+i:04d} in folder {(100+i)//100:02d}",
        "config": cfg.to_dict(),
    }


def dataset_is_current(out_dir: str | os.PathLike, count: int, seed: int, *, multi: bool = False,
                       config: SceneConfig | None = None) -> bool:
    """True when out_dir holds a complete data set made by this generator version with these arguments
    (metadata.json is written only after the last sample, so an interrupted run reads as stale)."""
    path = os.path.join(os.fspath(out_dir), METADATA_FILE)
    try:
        with open(path) as f:
            stored = json.load(f)
    except (OSError, ValueError):
        return False
    expected = dataset_metadata(count, seed, multi=multi, config=config)
    return all(stored.get(k) == v for k, v in expected.items())


def _write_one(job) -> tuple[int, int]:
    out_dir, seed, index, multi, config = job
    scene = generate_sample(seed, index, multi=multi, config=config)
    folder, number = sample_location(out_dir, index)
    write_cornell_sample(folder, number, rgb=scene.rgb, depth=scene.depth, rectangles=scene.rectangles,
                         negatives=scene.negatives, object_ids=scene.object_ids if multi else None)
    return len(scene.rectangles), len(scene.negatives)


def _init_worker() -> None:
    cv2.setNumThreads(1)  # one process per core already


def generate_dataset(out_dir: str | os.PathLike, count: int, seed: int, *, multi: bool = False,
                     config: SceneConfig | None = None, workers: int = 1, progress: bool = False) -> dict:
    """Write samples 0..count-1 of (seed, multi, config) to out_dir in the Cornell layout, then metadata.json.

    workers > 1 uses a spawn-context process pool (safe next to JAX); the files do not depend on it.
    Returns the metadata plus 'positives' and 'negatives' (rectangle totals) and 'seconds'.
    """
    if int(count) != count or count < 0:
        raise ValueError(f"count must be a non-negative integer, got {count!r}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    sample_rng(seed, 0)  # validates the seed before any file is touched
    cfg = config or SceneConfig()
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    meta_path = os.path.join(out_dir, METADATA_FILE)
    if os.path.exists(meta_path):
        os.remove(meta_path)  # stale until the last sample is written
    jobs = [(out_dir, int(seed), i, bool(multi), cfg) for i in range(int(count))]
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="sample", desc=f"synthetic {'multi' if multi else 'single'}")
    counts = []
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            counts.append(_write_one(job))
            if bar is not None:
                bar.update()
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
            for result in pool.imap(_write_one, jobs, chunksize=4):
                counts.append(result)
                if bar is not None:
                    bar.update()
    if bar is not None:
        bar.close()
    meta = dataset_metadata(count, seed, multi=multi, config=cfg)
    with open(meta_path, "w") as f:
        json.dump(meta, f, indent=1)
    return {**meta, "positives": int(sum(p for p, _ in counts)), "negatives": int(sum(n for _, n in counts)),
            "seconds": time.perf_counter() - start}
