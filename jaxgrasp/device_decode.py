"""Grasp decoding on the device: `jaxgrasp.decode`'s recipe as one jit-compiled, batched function.

Why a separate module: `jaxgrasp.decode` is the numpy/scipy reference the torch-only robot path imports
without JAX. This one returns fixed-size (B, k) arrays so decoding runs next to the forward pass and only
k grasps per image, not four full maps, come back to the host.

The steps follow the reference exactly (see `jaxgrasp.decode`'s docstring):

1. quality is smoothed like `scipy.ndimage.gaussian_filter(q, 2, mode='nearest', truncate=4)`: the same
   normalised kernel (radius int(4 sigma + 0.5)), separable, rows then columns, edge ('nearest') padding,
   and scipy's summation order for a symmetric kernel (centre tap, then the pairs x[i-j] + x[i+j] from the
   outermost in). Angle (atan2(sin, cos) / 2, sigma 2) and width (width * width_scale, sigma 1) are only
   read at the k peaks, so they are smoothed there alone (the same sums on a (2r+1)^2 patch with clamped
   indices), not over the whole map. The class head's quality is its grasp probability,
   1 - softmax(logits)[..., 0] (`jaxgrasp.decode.foreground_probability`), and its angle the centre of argmax
   over classes 1..18 (ties -> lowest class), unsmoothed.
2. Decisions are taken on the reference's quality key (q rounded to a multiple of 2^-24,
   `jaxgrasp.decode.quality_key`): a peak's key equals the maximum key of its (2d+1)^2 window clipped at the
   edges (a max-pool with -inf padding), its quality is > threshold and it lies >= d pixels from every border
   (exclude_border).
3. k rounds of: take the best remaining candidate (the first maximum key in row-major order: ties -> lowest
   row then column, the reference's lexsort order), then drop every candidate within d pixels (Chebyshev)
   of it. That is the reference's greedy scan, whose suppression only depends on the kept set. Quality is
   reported clipped to [0, 1].

Precision. The reference smooths in float64. `decode_device(precision='float64')` (the default) does too,
inside a `jax.enable_x64` context. Its sums may differ from scipy's in the last bit (XLA fuses multiply-adds
on some CPUs and not on others), which the key absorbs, so its positions are the reference's on every CPU
and its values agree to ~1e-15. `precision='float32'` is ~1.7x faster on a 2-core CPU; its smoothing errs by
a few float32 ulps (~1e-7), comparable to the quantum, so on nearly flat tops (GG-CNN target maps of rotated
rectangles) a neighbouring pixel can come out as the best peak. On smooth or random-network maps no
difference was seen.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.decode import TIE_QUANTUM
from jaxgrasp.grasp import NUM_ANGLE_CLASSES, WIDTH_SCALE, Grasp, plane

Q_SIGMA = 2.0
ANGLE_SIGMA = 2.0
WIDTH_SIGMA = 1.0
TRUNCATE = 4.0
OUTPUT_KEYS = ("x", "y", "angle", "width", "quality", "valid")


def gaussian_kernel(sigma: float, truncate: float = TRUNCATE) -> np.ndarray:
    """scipy.ndimage's 1-D Gaussian weights (radius int(truncate * sigma + 0.5)), float64, symmetric."""
    radius = int(truncate * float(sigma) + 0.5)
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    phi = np.exp(-0.5 / (float(sigma) ** 2) * x**2)
    return phi / phi.sum()


def _symmetric_sum(take, weights: np.ndarray, dtype) -> jax.Array:
    """sum_j w_j take(j) in scipy's order for a symmetric kernel: w_0 x_0, then + w_j (x_-j + x_j), outermost first."""
    r = len(weights) // 2
    w = [jnp.asarray(v, dtype) for v in weights[r:]]  # w[j] for j = 0..r
    out = take(0) * w[0]
    for j in range(r, 0, -1):
        out = out + (take(-j) + take(j)) * w[j]
    return out


def smooth(m: jax.Array, sigma: float) -> jax.Array:
    """gaussian_filter(m, sigma, mode='nearest', truncate=4) of (..., H, W) maps, rows then columns."""
    weights = gaussian_kernel(sigma)
    r = len(weights) // 2
    for axis in (m.ndim - 2, m.ndim - 1):
        n = m.shape[axis]
        pad = [(0, 0)] * m.ndim
        pad[axis] = (r, r)
        padded = jnp.pad(m, pad, mode="edge")
        m = _symmetric_sum(lambda o, p=padded, a=axis, n=n: jax.lax.slice_in_dim(p, r + o, r + o + n, axis=a),
                           weights, m.dtype)
    return m


def _smooth_at(m: jax.Array, rows: jax.Array, cols: jax.Array, sigma: float) -> jax.Array:
    """`smooth(m, sigma)` read at (B, K) positions, computed on (2r+1)^2 patches with clamped indices."""
    weights = gaussian_kernel(sigma)
    r = len(weights) // 2
    h, w = m.shape[-2:]
    offsets = jnp.arange(-r, r + 1)
    ri = jnp.clip(rows[..., None] + offsets, 0, h - 1)  # (B, K, P)
    ci = jnp.clip(cols[..., None] + offsets, 0, w - 1)
    b = jnp.arange(m.shape[0])[:, None, None, None]
    patch = m[b, ri[..., :, None], ci[..., None, :]]  # (B, K, P, P): [row offset, col offset]
    # Rows first: for every column of the patch, the row pass at the centre row; then the column pass.
    by_col = _symmetric_sum(lambda o: patch[..., r + o, :], weights, m.dtype)  # (B, K, P)
    return _symmetric_sum(lambda o: by_col[..., r + o], weights, m.dtype)


def _planes(maps: dict, name: str, dtype, batch_ndim: int = 3) -> jax.Array:
    m = plane(jnp.asarray(maps[name]), batch_ndim)
    if m.ndim != batch_ndim:
        raise ValueError(f"decode_device: map '{name}' must be (B, H, W) or (B, H, W, 1), got {tuple(m.shape)}")
    return m.astype(dtype)


def _window_max(m: jax.Array, d: int, axis: int) -> jax.Array:
    """Maximum over [i - d, i + d] along `axis`, clipped at the edges (-inf padding), by doubling: about
    log2(2d + 1) fused max passes instead of a (2d + 1)-wide reduce_window, which XLA's CPU backend runs slowly."""
    if d == 0:
        return m
    n, size = m.shape[axis], 2 * d + 1
    pad = [(0, 0)] * m.ndim
    pad[axis] = (d, d)
    cur = jnp.pad(m, pad, constant_values=-jnp.inf)  # cur[i] = max of the padded input over [i, i + span)
    span = 1
    while 2 * span <= size:
        length = cur.shape[axis] - span
        cur = jnp.maximum(jax.lax.slice_in_dim(cur, 0, length, axis=axis),
                          jax.lax.slice_in_dim(cur, span, span + length, axis=axis))
        span *= 2
    return jnp.maximum(jax.lax.slice_in_dim(cur, 0, n, axis=axis),
                       jax.lax.slice_in_dim(cur, size - span, size - span + n, axis=axis))


def find_peaks(q: jax.Array, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
               exclude_border: bool = True) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(rows, cols, valid), each (B, k), of the best peaks of already smoothed (B, H, W) quality maps, in
    q's dtype: the batched twin of `jaxgrasp.decode.peak_positions` (traceable; slot j's row and column are
    meaningless where valid is False)."""
    if q.ndim != 3:
        raise ValueError(f"peak_positions: quality must be (B, H, W), got {tuple(q.shape)}")
    d = int(min_distance)
    if d < 0:
        raise ValueError(f"peak_positions: min_distance must be >= 0, got {min_distance}")
    if int(max_grasps) < 1:
        raise ValueError(f"peak_positions: max_grasps must be >= 1, got {max_grasps}")
    bsz, h, w = q.shape
    neg = jnp.asarray(-jnp.inf, q.dtype)
    key = jnp.round(q * jnp.asarray(1.0 / TIE_QUANTUM, q.dtype))  # jaxgrasp.decode.quality_key; exact scale
    window_max = _window_max(_window_max(key, d, 1), d, 2)
    cand = (key == window_max) & (q > jnp.asarray(threshold, q.dtype))
    rr = jnp.arange(h)[:, None]
    cc = jnp.arange(w)[None, :]
    if exclude_border and d > 0:
        inside = (rr >= d) & (rr < h - d) & (cc >= d) & (cc < w - d)
        cand = cand & inside[None]
    score = jnp.where(cand, key, neg)
    bi = jnp.arange(bsz)
    rows, cols, valid = [], [], []
    for _ in range(int(max_grasps)):
        # The first maximum in row-major order (lowest row, then column), in two levels: XLA's CPU argmax over
        # H*W values is ~10x slower than a max per row plus argmax of small boolean arrays.
        row_max = jnp.max(score, axis=2)  # (B, H)
        best = jnp.max(row_max, axis=1)
        r = jnp.argmax(row_max == best[:, None], axis=1)
        c = jnp.argmax(score[bi, r] == best[:, None], axis=1)
        ok = cand[bi, r, c]
        near = (jnp.abs(rr[None] - r[:, None, None]) <= d) & (jnp.abs(cc[None] - c[:, None, None]) <= d)
        cand = cand & ~near
        score = jnp.where(near, neg, score)
        rows.append(r)
        cols.append(c)
        valid.append(ok)
    return jnp.stack(rows, 1).astype(jnp.int32), jnp.stack(cols, 1).astype(jnp.int32), jnp.stack(valid, 1)


peak_positions = jax.jit(find_peaks, static_argnames=("max_grasps", "min_distance", "exclude_border"))


def decode_arrays(maps: dict, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
                  width_scale: float = WIDTH_SCALE, exclude_border: bool = True, dtype=jnp.float32
                  ) -> dict[str, jax.Array]:
    """The traceable decoding behind `decode_device`, in `dtype` (float64 needs x64 enabled while tracing):
    for fusing decoding into one's own jit-compiled function. Same arguments and outputs."""
    classes = "angle_logits" in maps
    for key in ("width",) if classes else ("quality", "width"):
        if key not in maps:
            raise KeyError(f"decode_device: maps lack '{key}' (have {sorted(maps)})")
    if classes:
        logits = jnp.asarray(maps["angle_logits"])
        if logits.ndim != 4 or logits.shape[-1] != NUM_ANGLE_CLASSES:
            raise ValueError(f"decode_device: map 'angle_logits' must be (B, H, W, {NUM_ANGLE_CLASSES}), "
                             f"got {tuple(logits.shape)}")
        q = smooth(foreground_probability(logits.astype(dtype)), Q_SIGMA)
    else:
        q = smooth(_planes(maps, "quality", dtype), Q_SIGMA)
    rows, cols, valid = find_peaks(q, max_grasps, min_distance, threshold, exclude_border)
    bi = jnp.arange(q.shape[0])[:, None]
    width = _planes(maps, "width", dtype)
    width = _smooth_at(width * jnp.asarray(width_scale, width.dtype), rows, cols, WIDTH_SIGMA)
    if classes:
        cls = jnp.argmax(logits[bi, rows, cols, 1:], axis=-1) + 1  # (B, K)
        angle = jnp.radians(-90.0 + 10.0 * (cls.astype(q.dtype) - 1.0))
    elif "cos" in maps and "sin" in maps:
        angle_map = jnp.arctan2(_planes(maps, "sin", dtype), _planes(maps, "cos", dtype)) / 2.0
        angle = _smooth_at(angle_map, rows, cols, ANGLE_SIGMA)
    else:
        raise KeyError(f"decode_device: maps need 'cos' and 'sin' or 'angle_logits' (have {sorted(maps)})")
    quality = jnp.clip(q[bi, rows, cols], 0.0, 1.0)  # jaxgrasp.decode.clip_quality
    return {"x": cols, "y": rows, "angle": angle, "width": width, "quality": quality, "valid": valid}


def foreground_probability(logits: jax.Array) -> jax.Array:
    """`jaxgrasp.decode.foreground_probability` in the logits' dtype: (B, H, W, 19) -> (B, H, W)."""
    e = jnp.exp(logits - jnp.max(logits, axis=-1, keepdims=True))
    return jnp.sum(e[..., 1:], axis=-1) / jnp.sum(e, axis=-1)


_decode_jit = jax.jit(decode_arrays, static_argnames=("max_grasps", "min_distance", "exclude_border", "dtype"))
PRECISIONS = ("float64", "float32")


def decode_device(maps: dict, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
                  width_scale: float = WIDTH_SCALE, exclude_border: bool = True, precision: str = "float64"
                  ) -> dict[str, jax.Array]:
    """Batched, jit-compiled decoding of network maps (B, H, W[, 1]) keyed like `jaxgrasp.decode.grasp_maps`
    ('quality', 'width' and 'cos'/'sin' or (B, H, W, 19) 'angle_logits'), numpy or device arrays.

    Returns (B, k) arrays, k = max_grasps: 'x' (column) and 'y' (row) int32, 'angle' (radians), 'width'
    (px), 'quality', and bool 'valid' (False on the slots beyond an image's peaks, whose other entries are
    meaningless; valid slots come first), best first, as `jaxgrasp.decode.decode_maps` returns them per image.
    `precision`: see the module docstring. Call it outside jit (float64 switches x64 on for its own trace);
    inside one's own jit use `decode_arrays`.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"decode_device: precision must be one of {PRECISIONS}, got {precision!r}")
    kw = dict(max_grasps=int(max_grasps), min_distance=int(min_distance), threshold=threshold,
              width_scale=width_scale, exclude_border=bool(exclude_border))
    if precision == "float32":
        return _decode_jit(maps, dtype=jnp.float32, **kw)
    with jax.enable_x64(True):
        return _decode_jit(maps, dtype=jnp.float64, **kw)


def to_grasps(decoded: dict) -> list[list[Grasp]]:
    """The (B, k) arrays of `decode_device` as one list of Grasps per image (valid slots only, best first)."""
    d = {k: np.asarray(jax.device_get(decoded[k])) for k in OUTPUT_KEYS}
    out = []
    for i in range(d["valid"].shape[0]):
        grasps = []
        for j in np.flatnonzero(d["valid"][i]):
            w = float(d["width"][i, j])
            grasps.append(Grasp(x=int(d["x"][i, j]), y=int(d["y"][i, j]), angle=float(d["angle"][i, j]), width=w,
                                length=w / 2, quality=float(d["quality"][i, j])))
        out.append(grasps)
    return out


def decode_batch(maps: dict, max_grasps: int = 1, min_distance: int = 20, threshold: float = 0.2,
                 width_scale: float = WIDTH_SCALE, exclude_border: bool = True, precision: str = "float64"
                 ) -> list[list[Grasp]]:
    """Per image of a batch, what `jaxgrasp.decode.decode_maps` returns, decoded on the device.

    For the evaluation path: `maps` may be the eval step's device arrays (no full-map transfer), and entry i
    matches `decode_maps({k: v[i] ...}, max_grasps, min_distance)` as `score_batch` calls it (positions
    identical; values to ~1e-15 in float64, float32 rounding with precision='float32', see the module docstring).
    """
    return to_grasps(decode_device(maps, max_grasps=max_grasps, min_distance=min_distance, threshold=threshold,
                                   width_scale=width_scale, exclude_border=exclude_border, precision=precision))

