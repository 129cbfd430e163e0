"""Host-side reference decoding of one image's network maps into grasps, as GG-CNN post-processes them.

numpy/scipy only (no JAX), deterministic, so that an on-device decoder can be tested against it:

1. `smooth_maps`: q = gaussian(q, 2), angle = gaussian(atan2(sin, cos) / 2, 2),
   width_px = gaussian(width * width_scale, 1). scipy.ndimage.gaussian_filter with mode='nearest' and
   truncate=4 is what GG-CNN's skimage.filters.gaussian computes; all in float64.
   The class head's q is its classifier's grasp probability (`grasp_maps`), not its regressed quality map.
2. `decode_grasps`: local maxima like skimage's peak_local_max(min_distance, threshold_abs, num_peaks,
   exclude_border=True) as GG-CNN calls it, on the quality *key* (below): a peak's key equals the maximum
   key of its (2 d + 1)^2 window (clipped at the image edge), its quality is > threshold, and it lies at
   least d pixels from every border. Candidates are taken in order of (key descending, row, column); one
   within d pixels (Chebyshev) of a kept peak, which can only happen on a plateau, is dropped. Each peak
   becomes Grasp(x=col, y=row, angle, width=width_px, length=width_px / 2, quality=q clipped to [0, 1]).

Ties. Smoothing sums many products, and CPUs (AVX-512 or not, fused multiply-adds or not) round those sums
differently in the last bit, so on a plateau or a near tie "the maximum" would depend on the machine. Every
decision is therefore taken on `quality_key(q)`, the quality rounded to a multiple of `TIE_QUANTUM` (2^-24,
float32's resolution at 1): values that round to the same multiple are ties, and ties go to the lowest row,
then column. The rounding noise (~1e-16) can change a key only for a value within ~1e-16 of a rounding
boundary (odd multiples of 2^-25), about one value in 10^8, so the same maps give the same grasps on every
machine and in `jaxgrasp.device_decode`, which applies the same rule.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from jaxgrasp.grasp import NUM_ANGLE_CLASSES, WIDTH_SCALE, Grasp, angle_to_class, class_to_angle, plane

Q_SIGMA = 2.0
ANGLE_SIGMA = 2.0
WIDTH_SIGMA = 1.0
TIE_QUANTUM = 2.0**-24  # quality differences below this are ties (see the module docstring)


def _plane(a, name: str) -> np.ndarray:
    """(H, W) float64 from an (H, W) or (H, W, 1) numpy or JAX array."""
    m = plane(np.asarray(a, dtype=np.float64), 2)
    if m.ndim != 2:
        raise ValueError(f"map '{name}': expected shape (H, W) or (H, W, 1) for one image, got {m.shape}")
    return m


def _gaussian(m: np.ndarray, sigma: float) -> np.ndarray:
    return ndimage.gaussian_filter(m, sigma, mode="nearest", truncate=4.0)


def smooth_maps(quality, cos, sin, width, width_scale: float = WIDTH_SCALE):
    """GG-CNN's post-processing of raw maps -> (q, angle in radians, opening width in pixels), float64 (H, W)."""
    q, c, s, w = (_plane(m, n) for m, n in ((quality, "quality"), (cos, "cos"), (sin, "sin"), (width, "width")))
    if not (q.shape == c.shape == s.shape == w.shape):
        raise ValueError(f"maps differ in shape: quality {q.shape}, cos {c.shape}, sin {s.shape}, width {w.shape}")
    angle = np.arctan2(s, c) / 2.0
    return _gaussian(q, Q_SIGMA), _gaussian(angle, ANGLE_SIGMA), _gaussian(w * width_scale, WIDTH_SIGMA)


def quality_key(q) -> np.ndarray:
    """q rounded to a multiple of TIE_QUANTUM, as integer-valued float64 (exact: the quantum is a power of 2)."""
    return np.rint(np.asarray(q, dtype=np.float64) / TIE_QUANTUM)


def clip_quality(q):
    """Reported quality in [0, 1]: a normalised smoothing of values in [0, 1] can overshoot by rounding."""
    return np.clip(q, 0.0, 1.0)


def peak_positions(q, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
                   exclude_border: bool = True) -> np.ndarray:
    """(K, 2) int (row, col) of up to max_grasps local maxima of q, best first (see the module docstring)."""
    q = _plane(q, "quality")
    d = int(min_distance)
    if d < 0:
        raise ValueError(f"min_distance must be >= 0, got {min_distance}")
    key = quality_key(q)
    # mode='nearest' makes the window maximum that of the window clipped to the image.
    peak = (key == ndimage.maximum_filter(key, size=2 * d + 1, mode="nearest")) & (q > threshold)
    if exclude_border and d > 0:
        peak[:d] = peak[-d:] = False
        peak[:, :d] = peak[:, -d:] = False
    rows, cols = np.nonzero(peak)
    order = np.lexsort((cols, rows, -key[rows, cols]))
    kept: list[tuple[int, int]] = []
    for r, c in zip(rows[order], cols[order]):
        if len(kept) >= max_grasps:
            break
        if all(max(abs(r - kr), abs(c - kc)) > d for kr, kc in kept):
            kept.append((int(r), int(c)))
    return np.array(kept, dtype=np.int64).reshape(-1, 2)


def decode_distance(input_size: int, crop_size: int | None) -> int:
    """GG-CNN's 20-px peak spacing at 300 px, scaled to the network input's pixels (crop_size -> input_size)."""
    scale = input_size / (crop_size or input_size)
    return max(1, int(round(20 * scale)))


def decode_grasps(q, angle, width_px, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
                  exclude_border: bool = True) -> list[Grasp]:
    """Grasps at the local maxima of the smoothed quality map, sorted by quality (best first)."""
    q, angle, width_px = _plane(q, "quality"), _plane(angle, "angle"), _plane(width_px, "width")
    if not (q.shape == angle.shape == width_px.shape):
        raise ValueError(f"maps differ in shape: quality {q.shape}, angle {angle.shape}, width {width_px.shape}")
    grasps = []
    for r, c in peak_positions(q, max_grasps, min_distance, threshold, exclude_border):
        w = width_px[r, c]
        grasps.append(Grasp(x=c, y=r, angle=angle[r, c], width=w, length=w / 2, quality=clip_quality(q[r, c])))
    return grasps


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e / e.sum(axis=-1, keepdims=True)


def foreground_probability(logits) -> np.ndarray:
    """1 - softmax(logits)[..., 0] in float64, as sum(exp(l_1..18 - m)) / sum(exp(l - m)) so that it keeps its
    precision where the background's probability is near 1."""
    logits = np.asarray(logits, dtype=np.float64)
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return e[..., 1:].sum(axis=-1) / e.sum(axis=-1)


def grasp_maps(maps: dict, width_scale: float = WIDTH_SCALE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(quality, angle, width in px) of one image's network maps, smoothed as decoding sees them.

    Maps are keyed like render_grasp_maps ('quality', 'cos', 'sin', 'width'). With 'angle_logits' (H, W, 19)
    in place of cos/sin (the class head), the quality decoded is the classifier's grasp probability
    (`foreground_probability`), smoothed like a quality map; the head's regressed 'quality' map is not read.
    Why: the cross-entropy that trains the classes weighs grasp pixels 40 times (`--grasp-weight`), the
    quality MSE does not. On the real crops the class probability put the top-1 grasp on a true rectangle
    more often on val (+1.6 points over 7 runs), about as often on test (+0.4; docs/real-crops.md). The
    angle at each pixel is the centre of the best non-background class (argmax over classes 1..18; ties ->
    lowest class), not smoothed: a blurred class angle would fall between classes and blur across the +-90
    degree wrap. Width is smoothed as in `smooth_maps`.
    """
    if "width" not in maps:
        raise KeyError(f"decode_maps: maps lack 'width' (have {sorted(maps)})")
    if "angle_logits" in maps:
        logits = np.asarray(maps["angle_logits"], dtype=np.float64)
        if logits.ndim != 3 or logits.shape[-1] != NUM_ANGLE_CLASSES:
            raise ValueError(
                f"map 'angle_logits': expected shape (H, W, {NUM_ANGLE_CLASSES}) for one image, got {logits.shape}"
            )
        q = _gaussian(foreground_probability(logits), Q_SIGMA)
        width_px = _gaussian(_plane(maps["width"], "width") * width_scale, WIDTH_SIGMA)
        angle = class_to_angle(np.argmax(logits[..., 1:], axis=-1) + 1)
        return q, angle, width_px
    if "quality" not in maps:
        raise KeyError(f"decode_maps: maps lack 'quality' (have {sorted(maps)})")
    if "cos" in maps and "sin" in maps:
        return smooth_maps(maps["quality"], maps["cos"], maps["sin"], maps["width"], width_scale)
    raise KeyError(f"decode_maps: maps need 'cos' and 'sin' or 'angle_logits' (have {sorted(maps)})")


def decode_maps(maps: dict, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
                width_scale: float = WIDTH_SCALE, exclude_border: bool = True) -> list[Grasp]:
    """Grasps of one image's maps (`grasp_maps` for the keys and the smoothing), best first."""
    q, angle, width_px = grasp_maps(maps, width_scale)
    return decode_grasps(q, angle, width_px, max_grasps, min_distance, threshold, exclude_border)


def mirrored_classes() -> np.ndarray:
    """Class c -> the class of the mirrored angle (a left-right mirror maps theta to -theta)."""
    return np.array([0] + [int(angle_to_class(-class_to_angle(c))) for c in range(1, NUM_ANGLE_CLASSES)])


def flip_average(maps: dict, mirrored: dict) -> dict:
    """Test-time flip: the maps of a batch (B, H, W[, k]) averaged with `mirrored`, the same network's maps of
    the left-right mirrored batch, mirrored back (columns reversed; theta -> -theta: sin 2theta negated, angle
    classes mirrored). Quality, cos, sin and width are averaged; the class logits become the log of the
    averaged class probabilities, so that a softmax of them is that average. Same keys as `maps`; numpy.

    Why: on the real crops the average placed the top-1 grasp better (+2.4 points on val, +1.8 on test over
    7 runs; docs/real-crops.md), for twice the forward passes."""
    out = {}
    for key, value in maps.items():
        a = np.asarray(value, np.float64)
        b = np.asarray(mirrored[key], np.float64)[:, :, ::-1]
        if key == "angle_logits":
            out[key] = np.log((_softmax(a) + _softmax(b)[..., mirrored_classes()]) / 2)
        else:
            out[key] = (a - b) / 2 if key == "sin" else (a + b) / 2
    return out
