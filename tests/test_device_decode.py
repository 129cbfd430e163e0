"""On-device decoding against the host reference (jaxgrasp.decode): smoothing, window maxima, tie and order
rules, and whole grasps on random fields, rendered target maps and randomly initialised networks."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import ndimage

from jaxgrasp.decode import decode_maps, foreground_probability
from jaxgrasp.decode import peak_positions as host_peaks
from jaxgrasp.device_decode import (
    _smooth_at,
    _window_max,
    decode_arrays,
    decode_batch,
    decode_device,
    gaussian_kernel,
    peak_positions,
    smooth,
)
from jaxgrasp.grasp import NUM_ANGLE_CLASSES, Grasp, render_grasp_maps
from jaxgrasp.training.evaluate import score_batch

REGRESSION_KEYS = ("quality", "cos", "sin", "width")


def smooth_fields(rng, shape, scale=4.0):
    """Random smooth fields with several local maxima (ties practically never happen)."""
    z = rng.normal(size=shape)
    return np.stack([ndimage.gaussian_filter(zi, scale) for zi in z]).astype(np.float32) * 2 * scale


def random_maps(seed, shape=(6, 96, 112)):
    rng = np.random.default_rng(seed)
    maps = {k: smooth_fields(rng, shape) for k in REGRESSION_KEYS}
    maps["quality"] = maps["quality"] * 0.3 + 0.35
    maps["width"] = np.abs(maps["width"]) * 0.2
    return maps


def rendered_maps(seed, n_images=6, shape=(96, 112)):
    """GG-CNN target maps of a few random rectangles: quality plateaus of exactly 1, the hard case for ties."""
    rng = np.random.default_rng(seed)
    h, w = shape
    out = []
    for _ in range(n_images):
        grasps = [Grasp(rng.uniform(15, w - 15), rng.uniform(15, h - 15), rng.uniform(-1.6, 1.6),
                        rng.uniform(20, 60), rng.uniform(10, 30)) for _ in range(rng.integers(1, 5))]
        out.append(render_grasp_maps(np.stack([g.to_rectangle() for g in grasps]), shape))
    return {k: np.stack([m[k] for m in out]) for k in REGRESSION_KEYS + ("angle_class",)}


def assert_same_grasps(maps, max_grasps, min_distance, precision="float64", **kw):
    """Device grasps equal the host's per image: same positions in the same order, values to the precision's
    rounding. Returns how many grasps were compared."""
    device = decode_batch(maps, max_grasps=max_grasps, min_distance=min_distance, precision=precision, **kw)
    rel = 1e-12 if precision == "float64" else 1e-5
    total = 0
    for i, got in enumerate(device):
        want = decode_maps({k: np.asarray(v[i]) for k, v in maps.items()}, max_grasps=max_grasps,
                           min_distance=min_distance, **kw)
        assert [(g.x, g.y) for g in got] == [(g.x, g.y) for g in want], f"image {i}"
        for g, r in zip(got, want):
            assert g.quality == pytest.approx(r.quality, rel=rel, abs=rel)
            assert g.width == pytest.approx(r.width, rel=rel, abs=rel)
            assert g.length == pytest.approx(r.length, rel=rel, abs=rel)
            assert abs((g.angle - r.angle + math.pi / 2) % math.pi - math.pi / 2) < rel
        total += len(want)
    return total


def assert_float32_follows_the_rule(maps, max_grasps, min_distance, tol=1e-6):
    """float32 device grasps against the float64 host where a near tie may go either way (one float32 step of
    the smoothing sums decides it): per image as many grasps, each at a window maximum of the host's smoothed
    quality and as high as the host's grasp of that rank (both within `tol`), with the host's values at the
    device's pixel. Returns how many grasps were compared and how many sat on another pixel than the host's."""
    from jaxgrasp.decode import grasp_maps

    device = decode_batch(maps, max_grasps=max_grasps, min_distance=min_distance, precision="float32")
    total = moved = 0
    for i, got in enumerate(device):
        one = {k: np.asarray(v[i]) for k, v in maps.items()}
        want = decode_maps(one, max_grasps=max_grasps, min_distance=min_distance)
        q, angle, width = grasp_maps(one)
        assert len(got) == len(want), f"image {i}"
        for g, r in zip(got, want):
            y, x = int(g.y), int(g.x)
            window = q[max(y - min_distance, 0):y + min_distance + 1, max(x - min_distance, 0):x + min_distance + 1]
            assert q[y, x] >= window.max() - tol, f"image {i}: ({y}, {x}) is not a peak"
            assert q[y, x] == pytest.approx(r.quality, abs=tol), f"image {i}: ({y}, {x}) against {(r.y, r.x)}"
            assert g.quality == pytest.approx(min(q[y, x], 1.0), abs=tol)
            assert g.width == pytest.approx(width[y, x], rel=1e-5, abs=1e-5)
            assert abs((g.angle - angle[y, x] + math.pi / 2) % math.pi - math.pi / 2) < 1e-5
            moved += (g.x, g.y) != (r.x, r.y)
        total += len(want)
    return total, moved


def test_smoothing_matches_scipy_nearest_truncate4():
    rng = np.random.default_rng(0)
    for shape in ((2, 40, 52), (1, 5, 7)):  # the second is smaller than the sigma-2 kernel (17 taps)
        x = rng.normal(size=shape).astype(np.float32)
        for sigma in (2.0, 1.0):
            want = np.stack([ndimage.gaussian_filter(xi.astype(np.float64), sigma, mode="nearest", truncate=4.0)
                             for xi in x])
            rows = jnp.asarray(rng.integers(0, shape[1], (shape[0], 4)))
            cols = jnp.asarray(rng.integers(0, shape[2], (shape[0], 4)))
            got, at = jax.jit(lambda x, r, c, s=sigma: (smooth(x, s), _smooth_at(x, r, c, s)))(x, rows, cols)
            np.testing.assert_allclose(np.asarray(got), want, atol=2e-6)
            np.testing.assert_allclose(np.asarray(at), want[np.arange(shape[0])[:, None], rows, cols], atol=2e-6)
    assert len(gaussian_kernel(2.0)) == 17 and len(gaussian_kernel(1.0)) == 9
    assert gaussian_kernel(2.0).sum() == pytest.approx(1.0, abs=1e-15)


def test_window_max_is_clipped_maximum_filter():
    x = np.random.default_rng(0).normal(size=(2, 30, 33)).astype(np.float32)
    ds = (0, 1, 3, 20, 40)  # 40: the window is wider than the image
    got = jax.jit(lambda x: [_window_max(_window_max(x, d, 1), d, 2) for d in ds])(x)
    for d, g in zip(ds, got):
        want = np.stack([ndimage.maximum_filter(xi, size=2 * d + 1, mode="nearest") for xi in x])
        np.testing.assert_array_equal(np.asarray(g), want, err_msg=f"d={d}")


def peaks_of(q, k, **kw):
    """The first k of 5 slots: the greedy order makes them what k slots would give (and one compile serves)."""
    rows, cols, valid = peak_positions(jnp.asarray(q, jnp.float32)[None], 5, **kw)
    return [(int(r), int(c)) for r, c, v in zip(rows[0], cols[0], valid[0]) if v][:k]


def test_peak_rules_match_the_reference_cases():
    q = np.zeros((100, 100))
    q[30, 30], q[30, 40], q[70, 70], q[50, 80] = 0.9, 0.8, 0.5, 0.3
    cases = [dict(k=5), dict(k=5, min_distance=5), dict(k=2, min_distance=5), dict(k=5, threshold=0.5),
             dict(k=5, threshold=0.49), dict(k=5, threshold=0.95)]
    for case in cases:
        k = case.pop("k")
        assert peaks_of(q, k, **case) == [tuple(p) for p in host_peaks(q, k, **case)], case
    assert peaks_of(q, 5) == [(30, 30), (70, 70)]  # (30, 40) too close to (30, 30), (50, 80) to the border
    assert peaks_of(q, 5, threshold=0.5) == [(30, 30)]  # strict threshold
    edge = np.zeros((60, 60))
    edge[5, 30] = 1.0
    assert peaks_of(edge, 1) == []
    assert peaks_of(edge, 1, exclude_border=False) == [(5, 30)]
    assert peaks_of(edge, 1, min_distance=4) == [(5, 30)]
    assert peaks_of(np.zeros((100, 100)), 3, min_distance=5) == []
    rows, cols, valid = peak_positions(jnp.asarray(q, jnp.float32)[None], 2, min_distance=5)
    assert valid.shape == (1, 2) and [(int(r), int(c)) for r, c in zip(rows[0], cols[0])] == [(30, 30), (30, 40)]


def test_ties_break_by_row_then_column_and_plateaus_give_one_peak():
    q = np.zeros((80, 80))
    q[50, 25] = q[25, 50] = q[25, 25] = 0.7
    assert peaks_of(q, 3, min_distance=10) == [(25, 25), (25, 50), (50, 25)]
    plateau = np.zeros((80, 80))
    plateau[35:45, 30:40] = 0.6
    assert peaks_of(plateau, 5, min_distance=10) == [(35, 30)] == [tuple(p) for p in host_peaks(plateau, 5, 10)]
    # d = 0: every pixel of the plateau is a peak, in row-major order
    assert peaks_of(plateau, 3, min_distance=0) == [(35, 30), (35, 31), (35, 32)]
    # Two plateau pixels more than d apart both stay, as in the reference's greedy scan.
    assert peaks_of(plateau, 5, min_distance=4) == [tuple(p) for p in host_peaks(plateau, 5, min_distance=4)]


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_random_fields_decode_like_the_host(precision):
    for seed in (0, 1):
        maps = random_maps(seed)
        for d in (5, 20):
            assert assert_same_grasps(maps, 5, d, precision) >= 6  # about one peak per image or more
        assert assert_same_grasps(maps, 3, 5, precision, threshold=0.5, exclude_border=False) > 0


def test_rendered_target_maps_decode_like_the_host():
    for seed in (3, 11):
        maps = rendered_maps(seed)
        for d in (5, 20):
            assert assert_same_grasps(maps, 5, d) >= maps["quality"].shape[0] - 1  # one may lie near the border
    # trailing channel axis, as the network emits
    with_channel = {k: v[..., None] for k, v in maps.items() if k != "angle_class"}
    assert decode_batch(with_channel, 5, 5) == decode_batch({k: maps[k] for k in REGRESSION_KEYS}, 5, 5)


@pytest.mark.parametrize("head", ["regression", "classification"])
def test_random_network_maps_decode_like_the_host(head):
    """Maps of a randomly initialised network (its torch mirror: no XLA compile), blocky from the 8x upsample."""
    torch = pytest.importorskip("torch")
    from jaxgrasp.torch.networks import build_torch, run_torch

    torch.manual_seed(0)
    net = build_torch("squeezenet", head=head)
    rng = np.random.default_rng(5)
    x = ndimage.gaussian_filter(rng.normal(size=(6, 96, 112, 1)), (0, 4, 4, 0)).astype(np.float32) * 4
    maps = run_torch(net, x)
    q = maps["quality"]
    maps["quality"] = (q - q.mean()) / q.std() * 0.3 + 0.3  # bring its peaks above the 0.2 threshold
    if head == "classification":
        logits = maps["angle_logits"]
        assert logits.shape == (6, 96, 112, NUM_ANGLE_CLASSES)
        # The class head's quality is its grasp probability: set the background logit so that it is the
        # map above (clipped), as a random network's would be nearly flat.
        fg = np.clip(maps.pop("quality")[..., 0], 0.01, 0.99)
        rest = np.log(np.exp(logits[..., 1:]).sum(-1))
        logits[..., 0] = rest + np.log((1 - fg) / fg)
        np.testing.assert_allclose(foreground_probability(logits), fg, rtol=1e-4)
    assert assert_same_grasps(maps, 5, 5) > 6
    assert assert_same_grasps(maps, 5, 20) > 3
    # float32: the rule, not the pixels (a blocky map has near ties that one float32 step decides)
    total, moved = assert_float32_follows_the_rule(maps, 5, 5)
    assert total > 6 and moved <= total // 4


def test_fixed_shapes_and_valid_mask():
    maps = rendered_maps(4, n_images=3)
    out = decode_device({k: maps[k] for k in REGRESSION_KEYS}, max_grasps=7, min_distance=10)
    assert set(out) == {"x", "y", "angle", "width", "quality", "valid"}
    for v in out.values():
        assert v.shape == (3, 7)
    assert out["x"].dtype == jnp.int32 and out["valid"].dtype == jnp.bool_
    n_valid = np.asarray(out["valid"]).sum(axis=1)
    assert list(n_valid) == [len(g) for g in decode_batch(maps, 7, 10)]
    assert (n_valid < 7).all()  # a few rectangles have fewer peaks than slots: the rest is masked
    assert np.all(np.diff(np.asarray(out["valid"]).astype(int), axis=1) <= 0)  # valid slots come first


def test_near_ties_follow_the_tie_rule_in_every_precision():
    """A rotated rectangle's smoothed top: (63, 75) and (64, 74) are equal in exact arithmetic (their float64
    values differ by rounding, and differently on different CPUs) and (62, 76) is 4.5e-9 below them. All three
    round to one quality key, so in float64 the tie goes to the lowest row, on the host and the device.

    In float32 one step at ~1 is the tie quantum itself and the three values sit within a fraction of a step of
    a rounding midpoint, so which of them is highest depends on the summation order (XLA and scipy differ by
    one step): there only the rule is pinned, the pick is one of the tied pixels. The second peak is ~70 float32
    steps above its neighbours and is pinned in both."""
    from jaxgrasp.decode import TIE_QUANTUM, grasp_maps, quality_key

    maps = {k: v[3:4] for k, v in rendered_maps(3).items() if k in REGRESSION_KEYS}
    one = {k: v[0] for k, v in maps.items()}
    q = grasp_maps(one)[0]
    top = [(62, 76), (63, 75), (64, 74)]
    assert max(q[p] for p in top) - min(q[p] for p in top) < TIE_QUANTUM / 4
    assert len({quality_key(q[p]) for p in top}) == 1
    (want,) = [decode_maps(one, max_grasps=2, min_distance=5)]
    (exact,) = decode_batch(maps, 2, 5)
    (fast,) = decode_batch(maps, 2, 5, precision="float32")
    assert [(g.y, g.x) for g in want] == [(g.y, g.x) for g in exact] == [(62, 76), (76, 70)]
    assert len(fast) == 2 and (fast[0].y, fast[0].x) in top and (fast[1].y, fast[1].x) == (76, 70)
    assert fast[0].quality == pytest.approx(exact[0].quality, abs=4 * TIE_QUANTUM)
    assert decode_device(maps, 2, 5)["quality"].dtype == jnp.float64
    assert decode_device(maps, 2, 5, precision="float32")["quality"].dtype == jnp.float32
    assert jnp.zeros(1).dtype == jnp.float32  # the x64 context does not leak
    with pytest.raises(ValueError, match="precision"):
        decode_device(maps, precision="half")


def ulp_perturbed(maps, seed, ulps=8):
    """The maps in float64 with every value moved by up to `ulps` ulps: more than another CPU's rounding of
    the smoothing sums (a fused or unfused multiply-add, another summation order) moves the smoothed values."""
    rng = np.random.default_rng(seed)
    out = {}
    for k, v in maps.items():
        v = np.asarray(v, np.float64)
        out[k] = v + rng.integers(-ulps, ulps + 1, v.shape) * np.spacing(np.abs(v))
    return out


@pytest.mark.parametrize("kind", ["rendered", "random"])
def test_grasps_do_not_depend_on_the_last_bits(kind):
    """Decisions (which peaks, in which order) survive a perturbation of the maps by a few ulps, on the host
    and on the device: the tie rule, not the CPU's rounding, picks the pixel of a plateau."""
    maps = rendered_maps(3) if kind == "rendered" else random_maps(0)
    maps = {k: maps[k] for k in REGRESSION_KEYS}
    positions = lambda grasps: [(g.x, g.y) for g in grasps]  # noqa: E731
    for d in (5, 20):
        base = decode_batch(maps, 5, d)
        for seed in range(3):
            shaken = ulp_perturbed(maps, seed)
            for i, got in enumerate(decode_batch(shaken, 5, d)):
                assert positions(got) == positions(base[i]), (d, seed, i)
                host = decode_maps({k: v[i] for k, v in shaken.items()}, max_grasps=5, min_distance=d)
                assert positions(host) == positions(base[i]), (d, seed, i)
    for grasps in base:
        assert all(0.0 <= g.quality <= 1.0 for g in grasps)


def test_evaluation_path_gets_the_same_grasps_as_score_batch():
    maps = rendered_maps(6)
    rects = np.zeros((6, 3, 4, 2), np.float32)
    rects[:, 0] = Grasp(50, 50, 0.3, 40, 20).to_rectangle()
    batch = {"num_rectangles": np.array([1, 1, 0, 1, 2, 1]), "rectangles": rects,
             "image": np.zeros((6, 96, 112, 1)), "valid": np.array([True, True, True, False, True, True])}
    net_maps = {k: maps[k] for k in REGRESSION_KEYS}
    records = score_batch(net_maps, batch, top_k=5, min_distance=5)
    device = decode_batch(jax.device_put(net_maps), max_grasps=5, min_distance=5)
    assert [r["index"] for r in records] == [0, 1, 4, 5]  # no truth / padding rows are not scored
    for r in records:
        assert [(g.x, g.y) for g in r["grasps"]] == [(g.x, g.y) for g in device[r["index"]]]
        for g, d in zip(r["grasps"], device[r["index"]]):
            assert d.angle == pytest.approx(g.angle, abs=1e-12) and d.width == pytest.approx(g.width, rel=1e-12)
            assert d.quality == pytest.approx(g.quality, rel=1e-12)


def test_bad_inputs_name_the_map():
    q = np.zeros((1, 16, 16), np.float32)
    with pytest.raises(KeyError, match="'width'"):
        decode_device({"quality": q, "cos": q, "sin": q})
    with pytest.raises(KeyError, match="lack 'quality'"):  # the regression head needs its quality map
        decode_device({"cos": q, "sin": q, "width": q})
    with pytest.raises(KeyError, match="'cos' and 'sin'"):  # one of the two is not an angle
        decode_device({"quality": q, "cos": q, "width": q})
    with pytest.raises(KeyError, match="angle_logits"):
        decode_device({"quality": q, "width": q})
    with pytest.raises(ValueError, match="'cos'"):
        decode_device({"quality": q, "cos": q[0], "sin": q, "width": q})
    with pytest.raises(ValueError, match="angle_logits"):
        decode_device({"quality": q, "width": q, "angle_logits": np.zeros((1, 16, 16, 18), np.float32)})
    with pytest.raises(ValueError, match="min_distance"):
        decode_device({"quality": q, "cos": q, "sin": q, "width": q}, min_distance=-1)
    with pytest.raises(ValueError, match=r"quality must be \(B, H, W\), got \(16, 16\)"):
        peak_positions(q[0])


def default_case():
    """One image: a quality block of 0.5 whose peak lies exactly 20 px (the default min_distance) below the top
    border, and a block of 0.9 nearer a corner than that, which only exclude_border=False would keep."""
    q = np.zeros((1, 64, 64), np.float32)
    q[0, 17:24, 29:36] = 0.5
    q[0, 2:9, 2:9] = 0.9
    width = np.full_like(q, 0.1)
    return {"quality": q, "cos": np.ones_like(q), "sin": np.zeros_like(q), "width": width}


def test_defaults_are_the_references_and_every_argument_reaches_the_decoder():
    maps = default_case()
    (want,) = decode_maps({k: v[0] for k, v in maps.items()})  # the reference's defaults: one grasp
    assert (want.x, want.y) == (32, 20) and 0.2 < want.quality < 0.5
    (got,) = decode_batch(maps)[0]
    assert (got.x, got.y) == (32, 20) and got.width == pytest.approx(want.width, rel=1e-12)
    device = decode_device(maps)
    assert device["valid"].shape == (1, 1) and (int(device["x"][0, 0]), int(device["y"][0, 0])) == (32, 20)
    rows, cols, valid = peak_positions(smooth(jnp.asarray(maps["quality"]), 2.0))  # find_peaks' defaults
    assert valid.shape == (1, 1) and bool(valid[0, 0]) and (int(rows[0, 0]), int(cols[0, 0])) == (20, 32)
    # decode_arrays' own defaults, in its dtype (float32) while x64 is on, as inside one's own jit
    with jax.enable_x64(True):
        arrays = jax.jit(decode_arrays)(maps)
    assert arrays["valid"].shape == (1, 1) and bool(arrays["valid"][0, 0])
    assert (int(arrays["x"][0, 0]), int(arrays["y"][0, 0])) == (32, 20)
    assert {arrays[k].dtype for k in ("angle", "width", "quality")} == {jnp.dtype(jnp.float32)}
    # each argument of decode_batch is the decoder's
    assert decode_batch(maps, threshold=0.6) == [[]]
    assert decode_batch(maps, min_distance=21) == [[]]  # 20 px from the border is now too close
    assert [(g.x, g.y) for g in decode_batch(maps, exclude_border=False)[0]] == [(5, 5)]
    assert len(decode_batch(maps, max_grasps=2, min_distance=5)[0]) == 2
    (wide,) = decode_batch(maps, width_scale=2.0)[0]
    assert wide.width == pytest.approx(decode_maps({k: v[0] for k, v in maps.items()}, width_scale=2.0)[0].width)
    with pytest.raises(ValueError, match="precision"):
        decode_batch(maps, precision="float16")


def test_foreground_probability_is_stable_for_large_logits_anywhere_in_the_map():
    """Each pixel's softmax is shifted by its own maximum: a pixel 160 below another stays finite in float32."""
    from jaxgrasp.device_decode import foreground_probability as device_foreground

    logits = np.zeros((1, 1, 2, NUM_ANGLE_CLASSES), np.float32)
    logits[0, 0, 0] = 80.0
    logits[0, 0, 0, 0] = 81.0
    logits[0, 0, 1] = -80.0
    logits[0, 0, 1, 3] = -79.0
    got = np.asarray(device_foreground(jnp.asarray(logits)))
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, foreground_probability(logits), rtol=1e-5)


def class_maps():
    """18 images, image i a block of class i + 1 (of 1..18) on a background the class head is sure of."""
    logits = np.zeros((18, 48, 48, NUM_ANGLE_CLASSES), np.float32)
    logits[..., 0] = 5.0
    for i in range(18):
        logits[i, 21:28, 21:28, i + 1] = 10.0
    return {"angle_logits": logits, "width": np.full(logits.shape[:3], 0.1, np.float32)}


def test_the_class_heads_angle_is_the_class_centre_the_host_gives():
    maps = class_maps()
    got = decode_batch(maps, min_distance=5)
    for i, grasps in enumerate(got):
        (want,) = decode_maps({k: v[i] for k, v in maps.items()}, min_distance=5)
        (g,) = grasps
        assert (g.x, g.y) == (want.x, want.y) == (24, 24)
        # the value itself, not modulo 180 degrees: class k is -90 + 10 (k - 1) degrees, as on the host
        assert math.degrees(g.angle) == pytest.approx(-90.0 + 10.0 * i, abs=1e-9)
        assert g.angle == pytest.approx(want.angle, abs=1e-12)


def test_decode_arrays_computes_in_its_dtype_with_x64_on():
    """Inside one's own jit with x64 enabled, dtype=float32 keeps every map and result in float32."""
    with jax.enable_x64(True):
        regression = jax.jit(decode_arrays)(default_case())
        classes = jax.jit(decode_arrays, static_argnames="min_distance")(class_maps(), min_distance=5)
    for out in (regression, classes):
        assert {out[k].dtype for k in ("angle", "width", "quality")} == {jnp.dtype(jnp.float32)}
    assert np.degrees(np.asarray(classes["angle"][:, 0])) == pytest.approx(-90.0 + 10.0 * np.arange(18), abs=1e-4)


def test_reported_quality_is_clipped_to_0_1_like_the_host():
    maps = default_case()
    maps["quality"] = maps["quality"] * 3.0  # a block of 1.5: the smoothed peak is above 1
    (high,) = decode_batch(maps)[0]
    assert high.quality == 1.0 == decode_maps({k: v[0] for k, v in maps.items()})[0].quality
    maps["quality"] = maps["quality"] - 2.0  # all below 0, kept by a threshold below them
    (low,) = decode_batch(maps, threshold=-5.0)[0]
    assert low.quality == 0.0 == decode_maps({k: v[0] for k, v in maps.items()}, threshold=-5.0)[0].quality


def test_the_border_band_is_min_distance_wide_on_every_side_from_one_pixel():
    """A peak d px from an edge is inside, d - 1 px is not (the last row and column count: h - 1 - d is
    inside, h - d is not); d = 1 excludes the outermost ring, like the host."""
    for d in (1, 4):
        for r, c, inside in ((d, d, True), (d - 1, 30, False), (30, d - 1, False), (59 - d, 30, True),
                             (60 - d, 30, False), (30, 59 - d, True), (30, 60 - d, False)):
            q = np.zeros((60, 60))
            q[r, c] = 1.0
            want = [(r, c)] if inside else []
            assert peaks_of(q, 1, min_distance=d) == want == [tuple(p) for p in host_peaks(q, 1, min_distance=d)], \
                (d, r, c)


def test_keys_round_to_the_tie_quantum_not_finer():
    """Two peaks within one tie quantum (2^-24) of each other tie, so the first in row-major order wins,
    although the later one is higher by 0.3 of a quantum (a finer key would pick it): float64, as the host."""
    from jaxgrasp.decode import TIE_QUANTUM

    q = np.zeros((1, 40, 40))
    q[0, 8, 8], q[0, 30, 30] = 0.5 + 0.1 * TIE_QUANTUM, 0.5 + 0.4 * TIE_QUANTUM
    with jax.enable_x64(True):
        rows, cols, valid = peak_positions(jnp.asarray(q), 1, min_distance=2)
    assert (int(rows[0, 0]), int(cols[0, 0]), bool(valid[0, 0])) == (8, 8, True)
    assert [tuple(p) for p in host_peaks(q[0], 1, min_distance=2)] == [(8, 8)]


def test_float32_decoding_stays_float32_with_x64_on():
    """With x64 switched on around it, precision='float32' still decodes in float32 (its outputs' dtype), and
    compares with float32's 0.2 as it does with x64 off: a peak of exactly float32(0.2) is not above it in
    either (float64's 0.2 is below float32(0.2), so a float64 threshold would keep it), whether the threshold
    comes as a Python float or as numpy's float64 (which, unlike a Python float, would not yield to float32)."""
    maps = default_case()
    q = np.zeros((1, 40, 40), np.float32)
    q[0, 20, 20] = np.float32(0.2)
    _, _, x64_off = peak_positions(jnp.asarray(q), 1, min_distance=2)
    with jax.enable_x64(True):
        out = decode_device(maps, precision="float32")
        _, _, x64_on = peak_positions(jnp.asarray(q), 1, min_distance=2)
        _, _, numpy_threshold = peak_positions(jnp.asarray(q), 1, min_distance=2, threshold=np.float64(0.2))
        _, _, lower = peak_positions(jnp.asarray(q), 1, min_distance=2, threshold=0.19)
    assert {out[k].dtype for k in ("angle", "width", "quality")} == {jnp.dtype(jnp.float32)}
    assert not bool(x64_off[0, 0]) and not bool(x64_on[0, 0]) and not bool(numpy_threshold[0, 0])
    assert bool(lower[0, 0])


def test_a_bad_max_grasps_says_which_argument():
    with pytest.raises(ValueError, match="max_grasps must be >= 1, got 0"):
        peak_positions(jnp.zeros((1, 16, 16)), 0)
