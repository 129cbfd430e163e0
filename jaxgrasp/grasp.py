"""Grasp geometry: the `Grasp` value type, Cornell rectangles, rotated-rectangle IoU, the rectangle
metric, the paper's angle classes and the GG-CNN training-target maps.

Conventions (those of GG-CNN and GR-ConvNet):

* Pixel coordinates are x = column, y = row, with y pointing down the image.
* A Cornell rectangle is 4 corners p0..p3, a (4, 2) float array of (x, y); many rectangles are (N, 4, 2).
  Edge p0->p1 runs along the gripper's closing direction and its length is the opening width;
  edge p1->p2 is the jaw size.
* theta = atan2(-(y1 - y0), x1 - x0) of p0->p1, wrapped to [-pi/2, pi/2): positive is anti-clockwise
  on screen (the minus sign undoes the downward y axis). A grasp and its 180-degree twin are the same grasp.
* `Grasp.to_rectangle` emits corners in GG-CNN's order, which is also the real Cornell files' order:
  with d = (cos theta, -sin theta) (closing direction) and n = (sin theta, cos theta),
  p0 = c - w/2 d - l/2 n, p1 = c + w/2 d - l/2 n, p2 = c + w/2 d + l/2 n, p3 = c - w/2 d + l/2 n.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import cv2
import numpy as np

NUM_ANGLE_CLASSES = 19
BACKGROUND_CLASS = 0
WIDTH_SCALE = 150.0

_HALF_PI = math.pi / 2
# Angles within this many radians of the metric's threshold still pass, so that "exactly 30 degrees"
# passes despite rounding in atan2 and in the modulo.
_ANGLE_TOLERANCE = 1e-9


def wrap_angle(theta):
    """Wrap angles to [-pi/2, pi/2). Values already in range come back bit-identical."""
    t = np.asarray(theta, dtype=np.float64)
    out = np.where((t >= -_HALF_PI) & (t < _HALF_PI), t, np.mod(t + _HALF_PI, np.pi) - _HALF_PI)
    # The modulo can round up to exactly pi/2; that is the same grasp as -pi/2.
    out = np.where(out >= _HALF_PI, out - np.pi, out)
    return float(out) if out.ndim == 0 else out


@dataclasses.dataclass(frozen=True)
class Grasp:
    """One planar grasp: centre (x, y) in pixels, angle in radians, opening width and jaw size in pixels.

    The angle is wrapped to [-pi/2, pi/2) on construction (a grasp equals its 180-degree twin), and all
    fields are stored as Python floats, so values built from numpy or JAX scalars compare and hash cleanly.
    """

    x: float
    y: float
    angle: float
    width: float
    length: float
    quality: float | None = None

    def __post_init__(self):
        for name in ("x", "y", "angle", "width", "length"):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "angle", wrap_angle(self.angle))
        if self.quality is not None:
            object.__setattr__(self, "quality", float(self.quality))

    @classmethod
    def from_rectangle(cls, corners, quality: float | None = None) -> Grasp:
        """Grasp of a 4-corner rectangle: centroid of the corners, angle of p0->p1, |p0p1|, |p1p2|.

        Real Cornell rectangles are not exactly rectangular; this reading is GG-CNN's. For a true rectangle
        `Grasp.from_rectangle(r).to_rectangle()` gives back r when r's p0->p1 angle lies in [-pi/2, pi/2)
        and r is wound like `to_rectangle`'s output (p1->p2 along +n). Otherwise the same 4 points come
        back in another order: rotated by two (p2, p3, p0, p1) when p0->p1 points the other way (this also
        happens for angles within rounding of +pi/2, which atan2 may return as pi/2, wrapped to -pi/2),
        mirrored (p3, p2, p1, p0) for the opposite winding.
        """
        p = _as_rectangle(corners, "corners")
        e01 = p[1] - p[0]
        e12 = p[2] - p[1]
        angle = math.atan2(-e01[1], e01[0])
        centre = p.mean(axis=0)
        return cls(centre[0], centre[1], angle, math.hypot(*e01), math.hypot(*e12), quality)

    def to_rectangle(self) -> np.ndarray:
        """The (4, 2) float64 corners, in GG-CNN's order (see the module docstring)."""
        return corners(self.x, self.y, self.angle, self.width, self.length)[0]


def corners(x, y, angle, width, length) -> np.ndarray:
    """(N, 4, 2) corners of N grasps given as centres, closing-direction angles (radians), opening widths and
    jaw sizes (scalars or arrays of N), in GG-CNN's order (the module docstring): p0->p1 runs along the
    closing direction d = (cos a, -sin a) for the opening width, p1->p2 along n = (sin a, cos a) for the jaw.
    The readers build their rectangles with it from the formats that store a centre, an angle and two sizes."""
    x, y, angle, width, length = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, angle, width, length))
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = width / 2 * c, -width / 2 * s  # half the opening along the closing direction
    nx, ny = length / 2 * s, length / 2 * c  # half the jaw across it
    xs = np.stack([x - dx - nx, x + dx - nx, x + dx + nx, x - dx + nx], axis=-1)
    ys = np.stack([y - dy - ny, y + dy - ny, y + dy + ny, y - dy + ny], axis=-1)
    return np.stack([xs, ys], axis=-1)


def _as_rectangle(corners, what: str) -> np.ndarray:
    p = np.asarray(corners, dtype=np.float64)
    if p.shape != (4, 2):
        raise ValueError(f"{what}: expected a (4, 2) array of (x, y) corners, got shape {p.shape}")
    return p


def _as_rectangles(rects, what: str) -> np.ndarray:
    """(N, 4, 2) float64 from an array, a single (4, 2) rectangle or a sequence of Grasps."""
    if isinstance(rects, Grasp):
        return rects.to_rectangle()[None]
    if isinstance(rects, Sequence) and not isinstance(rects, np.ndarray) and len(rects) == 0:
        return np.zeros((0, 4, 2))
    if isinstance(rects, Sequence) and all(isinstance(g, Grasp) for g in rects):
        return grasps_to_rectangles(rects)
    p = np.asarray(rects, dtype=np.float64)
    if p.shape == (4, 2):
        p = p[None]
    if p.ndim != 3 or p.shape[1:] != (4, 2):
        raise ValueError(f"{what}: expected an (N, 4, 2) array of rectangles or Grasps, got shape {p.shape}")
    return p


def grasps_to_rectangles(grasps: Sequence[Grasp]) -> np.ndarray:
    """(N, 4, 2) corners of a sequence of grasps (N may be 0)."""
    if len(grasps) == 0:
        return np.zeros((0, 4, 2))
    f = np.array([(g.x, g.y, g.angle, g.width, g.length) for g in grasps], dtype=np.float64).T
    return corners(*f)


def rectangles_to_grasps(rects) -> list[Grasp]:
    """`Grasp.from_rectangle` of each of an (N, 4, 2) array."""
    return [Grasp.from_rectangle(r) for r in _as_rectangles(rects, "rects")]


def rectangle_angles(rects) -> np.ndarray:
    """(N,) angle of p0->p1 of each rectangle, wrapped to [-pi/2, pi/2)."""
    p = _as_rectangles(rects, "rects")
    e = p[:, 1] - p[:, 0]
    return np.atleast_1d(wrap_angle(np.arctan2(-e[:, 1], e[:, 0])))


# ----------------------------------------------------------------------------------------------- IoU


def _signed_area(p: np.ndarray) -> np.ndarray:
    """Shoelace signed area of polygons (..., K, 2); positive for anti-clockwise in (x, y) axes."""
    x, y = p[..., 0], p[..., 1]
    return 0.5 * np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def rectangle_iou(a, b) -> float:
    """Exact IoU of two rotated rectangles (4, 2), either winding: Sutherland-Hodgman clip + shoelace.

    Works for any two convex quadrilaterals. Zero-area inputs give 0.
    """
    a = _as_rectangle(a, "a")
    b = _as_rectangle(b, "b")
    area_a, area_b = _signed_area(a), _signed_area(b)
    if area_a < 0:
        a, area_a = a[::-1], -area_a
    if area_b < 0:
        b, area_b = b[::-1], -area_b
    if area_a <= 0 or area_b <= 0:
        return 0.0
    poly = [tuple(v) for v in a]
    for i in range(4):
        if not poly:
            break
        e0, e1 = b[i], b[(i + 1) % 4]
        ex, ey = e1[0] - e0[0], e1[1] - e0[1]
        # side > 0: left of the edge, i.e. inside an anti-clockwise polygon
        sides = [ex * (py - e0[1]) - ey * (px - e0[0]) for px, py in poly]
        out = []
        for j, (cur, s_cur) in enumerate(zip(poly, sides)):
            prev, s_prev = poly[j - 1], sides[j - 1]
            if s_cur >= 0:
                if s_prev < 0:
                    out.append(_lerp(prev, cur, s_prev / (s_prev - s_cur)))
                out.append(cur)
            elif s_prev >= 0:
                out.append(_lerp(prev, cur, s_prev / (s_prev - s_cur)))
        poly = out
    inter = abs(float(_signed_area(np.array(poly)))) if len(poly) >= 3 else 0.0
    union = area_a + area_b - inter
    return float(inter / union) if union > 0 else 0.0


def _lerp(p, q, t):
    return (p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]))


def rectangle_iou_many(a, bs) -> np.ndarray:
    """(N,) exact IoU of rectangle `a` (4, 2) against each of `bs` (N, 4, 2), vectorised over N.

    The intersection of two convex quadrilaterals is the convex hull of: corners of one inside the other
    and the crossings of their edges (at most 4 + 4 + 16 candidates). Valid candidates are ordered by
    angle about their mean and summed with the shoelace formula; invalid slots repeat the first point,
    which adds nothing. Independent of `rectangle_iou`'s clipping, which the tests compare it against.
    """
    a = _as_rectangle(a, "a")
    bs = _as_rectangles(bs, "bs")
    n = len(bs)
    if n == 0:
        return np.zeros(0)
    area_a, area_b = _signed_area(a), _signed_area(bs)
    if area_a < 0:
        a, area_a = a[::-1], -area_a
    flip = area_b < 0
    bs = np.where(flip[:, None, None], bs[:, ::-1], bs)
    area_b = np.abs(area_b)
    A = np.broadcast_to(a, bs.shape)

    # Tolerance for cross products (length^2), from each pair's own size: they involve differences only.
    scale = np.maximum(np.maximum(np.ptp(a, axis=0).max(), np.ptp(bs, axis=1).max(axis=1)), 1.0)
    eps = 1e-9 * scale * scale  # (N,)

    def inside(points, poly):  # points (N, P, 2) inside anti-clockwise poly (N, 4, 2) -> (N, P)
        e0 = poly[:, None, :, :]
        e = (np.roll(poly, -1, axis=1) - poly)[:, None, :, :]
        return np.all(_cross(e, points[:, :, None, :] - e0) >= -eps[:, None, None], axis=-1)

    a_in_b = inside(A, bs)
    b_in_a = inside(bs, A)

    # Edge i of a (p + t r) against edge j of b (q + u s), all 16 pairs.
    p = A[:, :, None, :]
    r = (np.roll(A, -1, axis=1) - A)[:, :, None, :]
    q = bs[:, None, :, :]
    s = (np.roll(bs, -1, axis=1) - bs)[:, None, :, :]
    denom = _cross(r, s)
    qp = q - p
    ok = np.abs(denom) > eps[:, None, None]
    safe = np.where(ok, denom, 1.0)
    t = _cross(qp, s) / safe
    u = _cross(qp, r) / safe
    tol = 1e-9
    ok &= (t >= -tol) & (t <= 1 + tol) & (u >= -tol) & (u <= 1 + tol)
    crossings = (p + t[..., None] * r).reshape(n, 16, 2)

    pts = np.concatenate([A, bs, crossings], axis=1)  # (N, 24, 2)
    valid = np.concatenate([a_in_b, b_in_a, ok.reshape(n, 16)], axis=1)
    count = valid.sum(axis=1)
    centre = np.sum(pts * valid[..., None], axis=1) / np.maximum(count, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - centre[:, None, 1], pts[..., 0] - centre[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1, kind="stable")
    pts = np.take_along_axis(pts, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    pts = np.where(valid[..., None], pts, pts[:, :1])
    inter = np.where(count >= 3, np.abs(_signed_area(pts)), 0.0)
    union = area_a + area_b - inter
    good = (area_a > 0) & (area_b > 0) & (union > 0)
    return np.where(good, inter / np.where(good, union, 1.0), 0.0)


# -------------------------------------------------------------------------------------------- metric


def grasp_correct(pred, truths, iou_threshold: float = 0.25, angle_threshold: float = np.pi / 6) -> bool:
    """The rectangle metric, as GG-CNN evaluates it: True when some truth has both
    angle difference <= angle_threshold (modulo pi, so 89 and -89 degrees are 2 degrees apart; exactly
    30 degrees passes) and IoU > iou_threshold (strictly).

    pred: a Grasp or a (4, 2) rectangle; truths: an (N, 4, 2) array or a sequence of Grasps. Angles of both
    are those of their rectangles' p0->p1 edge. No truths -> False.
    """
    pred_rect = pred.to_rectangle() if isinstance(pred, Grasp) else _as_rectangle(pred, "pred")
    truth_rects = _as_rectangles(truths, "truths")
    if len(truth_rects) == 0:
        return False
    pa = rectangle_angles(pred_rect)[0]
    diff = np.abs(np.mod(pa - rectangle_angles(truth_rects) + _HALF_PI, np.pi) - _HALF_PI)
    close = diff <= angle_threshold + _ANGLE_TOLERANCE
    if not close.any():
        return False
    return bool(np.any(rectangle_iou_many(pred_rect, truth_rects[close]) > iou_threshold))


# ------------------------------------------------------------------------------------- angle classes


def angle_to_class(theta):
    """Angle class 1..18 of angles in radians (any real value; taken modulo pi).

    Class c is the 10-degree bin centred at -90 + 10 (c - 1) degrees, half-open [centre - 5, centre + 5),
    so class 1 covers [-95, -85) degrees, i.e. [85, 90) and [-90, -85). Scalar in -> int, array in -> int32.
    Non-finite angles raise ValueError.
    """
    t = np.asarray(theta, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError(f"angle_to_class: angles must be finite, got {t[~np.isfinite(t)][:3]}")
    # The small offset keeps bin edges given in degrees (e.g. radians(-85)) in the upper bin.
    k = np.floor(np.mod(np.degrees(t) + 95.0, 180.0) / 10.0 + 1e-9).astype(np.int64) % 18
    c = (k + 1).astype(np.int32)
    return int(c) if c.ndim == 0 else c


def class_to_angle(c):
    """Centre angle in radians, -pi/2 + (c - 1) pi/18, of classes 1..18 (all in [-pi/2, pi/2)).

    The background class 0 has no angle: it and any other value outside 1..18 raise ValueError.
    Scalar in -> float, array in -> float64 array.
    """
    ci = np.asarray(c)
    if not np.issubdtype(ci.dtype, np.integer):
        if not np.all(np.mod(ci, 1) == 0):
            raise ValueError(f"class_to_angle: classes must be integers 1..18, got {ci}")
        ci = ci.astype(np.int64)
    bad = (ci < 1) | (ci > NUM_ANGLE_CLASSES - 1)
    if np.any(bad):
        raise ValueError(
            f"class_to_angle: classes must be in 1..{NUM_ANGLE_CLASSES - 1} "
            f"(class {BACKGROUND_CLASS} is background and has no angle), got {np.unique(ci[bad])[:5]}"
        )
    a = np.radians(-90.0 + 10.0 * (ci.astype(np.float64) - 1.0))
    return float(a) if a.ndim == 0 else a


# ---------------------------------------------------------------------------------- training targets

_SHIFT = 8  # fixed-point bits for cv2.fillPoly: sub-pixel corner positions
# The maps `render_grasp_maps` returns, which are the training targets the losses read by these keys.
MAP_KEYS = ("quality", "cos", "sin", "width", "angle_class")


def plane(m, ndim: int):
    """A single-channel map as `ndim` dimensions, (H, W) for one image or (B, H, W) for a batch: the networks
    emit them with a trailing channel axis of 1, targets and decoding have none. A map that already has `ndim`
    dimensions, or several channels (angle logits), comes back as it is. numpy and JAX arrays alike; every
    consumer of maps (losses, the eval step, both decoders) reads them through here."""
    return m[..., 0] if m.ndim == ndim + 1 and m.shape[-1] == 1 else m


def render_grasp_maps(rectangles, shape, width_scale: float = WIDTH_SCALE) -> dict[str, np.ndarray]:
    """GG-CNN training targets of one image's grasp rectangles (N, 4, 2) at `shape` (H, W).

    Returns float32 (H, W) maps 'quality', 'cos', 'sin', 'width' and int32 'angle_class'. Each rectangle
    is shrunk to 1/3 of its opening width about its centre (jaw size kept) and filled with
    quality 1, cos 2theta, sin 2theta, min(opening width / width_scale, 1) and angle_to_class(theta);
    later rectangles overwrite earlier ones. Outside every rectangle: quality 0, width 0, class 0, and,
    as in GG-CNN (which takes cos/sin of a zero angle map), cos 1 and sin 0. Pixels whose centre lies
    inside (or on the edge of) a shrunk rectangle are filled, by cv2.fillPoly with sub-pixel corners;
    rectangles partly outside the image are clipped, wholly outside ones leave no mark.
    """
    h, w = int(shape[0]), int(shape[1])
    rects = _as_rectangles(rectangles, "rectangles") if len(rectangles) else np.zeros((0, 4, 2))
    if not np.all(np.isfinite(rects)):
        raise ValueError("render_grasp_maps: rectangles contain non-finite corners")
    n = len(rects)
    labels = np.zeros((h, w), dtype=np.int32)  # 0 = background, i + 1 = rectangle i
    if n:
        e01 = rects[:, 1] - rects[:, 0]
        angle = np.atleast_1d(wrap_angle(np.arctan2(-e01[:, 1], e01[:, 0])))
        width = np.hypot(e01[:, 0], e01[:, 1])
        length = np.hypot(*(rects[:, 2] - rects[:, 1]).T)
        centre = rects.mean(axis=1)
        inner = corners(centre[:, 0], centre[:, 1], angle, width / 3.0, length)
        lo, hi = inner.min(axis=1), inner.max(axis=1)
        seen = (hi[:, 0] >= -0.5) & (lo[:, 0] <= w - 0.5) & (hi[:, 1] >= -0.5) & (lo[:, 1] <= h - 0.5)
        fixed = np.round(inner * (1 << _SHIFT)).astype(np.int32)
        for i in np.flatnonzero(seen):
            cv2.fillPoly(labels, [fixed[i]], int(i + 1), lineType=cv2.LINE_8, shift=_SHIFT)
        lut_angle = np.concatenate([[0.0], angle])
        lut_width = np.concatenate([[0.0], np.clip(width / width_scale, 0.0, 1.0)])
        lut_class = np.concatenate([[BACKGROUND_CLASS], np.atleast_1d(angle_to_class(angle))]).astype(np.int32)
    else:
        lut_angle = lut_width = np.zeros(1)
        lut_class = np.zeros(1, dtype=np.int32)
    lut_quality = np.concatenate([[0.0], np.ones(n)])
    return {
        "quality": lut_quality.astype(np.float32)[labels],
        "cos": np.cos(2 * lut_angle).astype(np.float32)[labels],
        "sin": np.sin(2 * lut_angle).astype(np.float32)[labels],
        "width": lut_width.astype(np.float32)[labels],
        "angle_class": lut_class[labels],
    }
