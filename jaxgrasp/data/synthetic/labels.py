"""Geometric grasp labels of the synthetic scenes, from the footprints alone.

A rectangle is positive when, over the jaw, the object's extent along the closing direction is contiguous
through the centre, narrower than the gripper's maximum opening, bounded by two nearly parallel faces square
to the closing direction (antipodal), and leaves room for the fingers (`_probe`); its opening width is that
extent plus a fixed margin and its jaw size is fixed. Candidate centres cover each object's footprint and
principal axes, angles are refined to the contact faces, and a spread-out subset is kept per object.
Negatives (cneg.txt) are the same centres rotated to an ungraspable angle, or with an opening narrower than
the object.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from jaxgrasp.data.synthetic.config import SceneConfig
from jaxgrasp.grasp import Grasp, grasps_to_rectangles


@dataclasses.dataclass
class _ProbeResult:
    valid: np.ndarray  # (K,) bool: a positive grasp under the strict rules
    loose: np.ndarray  # (K,) bool: passes the looser first-pass rules (angle still to be refined)
    chord: np.ndarray  # (K,) object extent across the jaws, px
    mid: np.ndarray  # (K,) offset of the extent's middle from the centre along the closing direction
    slope: np.ndarray  # (K,) mean tilt (tan) of the two contact faces relative to the jaw
    cost: np.ndarray  # (K,) how far from ideal (smaller is better)


class Padded:
    """A scene's label image with a zero border wide enough for any probe, flattened for fast gathers."""

    def __init__(self, labels: np.ndarray, cfg: SceneConfig):
        self.reach = int(math.ceil(cfg.max_opening_px + cfg.margin_px / 2 + cfg.finger_px)) + 2
        self.pad = self.reach + int(math.ceil(cfg.jaw_px)) + 2
        padded = np.pad(labels, self.pad)
        self.width = padded.shape[1]
        self.flat = padded.ravel()


def _probe(scene: Padded, obj: int, cx, cy, theta, cfg: SceneConfig, reach: int | None = None) -> _ProbeResult:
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


def object_grasps(scene: Padded, obj: int, mask: np.ndarray, x0: int, y0: int, cfg: SceneConfig):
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


def _negatives(scene: Padded, obj: int, positives: np.ndarray, cfg: SceneConfig) -> np.ndarray:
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


def assemble(per_object, cfg: SceneConfig):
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
    padded = Padded(labels.astype(np.int16), cfg)
    per_object = []
    for k in range(int(labels.max()) if labels.size else 0):
        ys, xs = np.nonzero(labels == k + 1)
        if not len(ys):
            per_object.append((np.zeros((0, 4)), np.zeros((0, 4))))
            continue
        y0, x0 = int(ys.min()), int(xs.min())
        mask = labels[y0:ys.max() + 1, x0:xs.max() + 1] == k + 1
        per_object.append(object_grasps(padded, k, mask, x0, y0, cfg))
    return assemble(per_object, cfg)
