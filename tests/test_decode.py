"""Host reference decoding: smoothing, peak finding, and maps -> grasps round trips."""

import math

import numpy as np
import pytest
from scipy import ndimage

from jaxgrasp.decode import (
    decode_grasps,
    decode_maps,
    flip_average,
    foreground_probability,
    mirrored_classes,
    peak_positions,
    smooth_maps,
)
from jaxgrasp.grasp import NUM_ANGLE_CLASSES, WIDTH_SCALE, Grasp, grasp_correct, render_grasp_maps


def angle_close(a, b, tol):
    return abs((a - b + math.pi / 2) % math.pi - math.pi / 2) <= tol


@pytest.mark.parametrize("deg", [0, 25, -60, 88, -89])
def test_rendered_grasp_decodes_back(deg):
    truth = Grasp(47, 45, math.radians(deg), 60, 30)
    maps = render_grasp_maps(truth.to_rectangle()[None], (96, 96))
    (g,) = decode_maps(maps)
    assert grasp_correct(g, truth.to_rectangle()[None])
    # The smoothed quality is flat (1 up to rounding) over the shrunk rectangle's interior: the peak is there.
    assert maps["quality"][int(g.y), int(g.x)] == 1
    assert angle_close(g.angle, truth.angle, 0.05)
    assert g.width == pytest.approx(60, abs=1.0) and g.length == pytest.approx(g.width / 2)
    assert 0.2 < g.quality <= 1  # smoothing a plateau of ones can overshoot 1 by rounding: reported clipped

    # With a peaked quality map the centre comes back exactly.
    rows, cols = np.mgrid[:96, :96]
    bump = np.exp(-((cols - 47) ** 2 + (rows - 45) ** 2) / 50.0)
    (g,) = decode_maps({**maps, "quality": bump})
    assert (g.x, g.y) == (47, 45)
    assert angle_close(g.angle, truth.angle, 0.02)
    assert g.width == pytest.approx(60, abs=0.1)


def test_trailing_channel_and_angle_logits():
    truth = Grasp(40, 44, math.radians(-40), 45, 20)
    maps = render_grasp_maps(truth.to_rectangle()[None], (88, 80))
    with_channel = {k: v[..., None] for k, v in maps.items() if k != "angle_class"}
    assert decode_maps(with_channel) == decode_maps(maps)

    # Classification head: a one-hot of the target class (background outside the grasp). Inside, the
    # background logit is the largest, yet the grasp probability (0.40) is the quality and the angle is the
    # best non-background class. The regressed quality map is not read: zeros leave the grasp where it was.
    logits = np.eye(NUM_ANGLE_CLASSES)[maps["angle_class"]] * 5.0
    inside = maps["angle_class"] > 0
    logits[inside, 0] = 5.5
    cls_maps = {"quality": np.zeros_like(maps["quality"]), "width": maps["width"][..., None], "angle_logits": logits}
    (g,) = decode_maps(cls_maps)
    assert g.angle == pytest.approx(math.radians(-40))  # class 6's centre, unsmoothed
    assert inside[int(g.y), int(g.x)]
    assert 0.3 < g.quality < foreground_probability(logits[inside][0]) + 1e-12
    assert grasp_correct(g, truth.to_rectangle()[None])
    assert decode_maps({k: v for k, v in cls_maps.items() if k != "quality"}) == [g]


def test_foreground_probability_is_one_minus_background_and_keeps_small_values():
    logits = np.random.default_rng(0).normal(size=(4, 5, NUM_ANGLE_CLASSES)) * 3
    p = np.exp(logits) / np.exp(logits).sum(-1, keepdims=True)
    np.testing.assert_allclose(foreground_probability(logits), 1 - p[..., 0], rtol=1e-12)
    sure = np.zeros(NUM_ANGLE_CLASSES)
    sure[0] = 60.0  # 1 - p0 is 0 in float64; the ratio keeps 18 e^-60
    assert foreground_probability(sure) == pytest.approx(18 * math.exp(-60), rel=1e-12)


def test_smooth_maps_matches_gg_cnn_recipe():
    rng = np.random.default_rng(1)
    q, c, s, w = rng.uniform(-1, 1, (4, 20, 24))
    sq, sa, sw = smooth_maps(q, c, s, w, width_scale=100.0)
    g = lambda m, sigma: ndimage.gaussian_filter(m, sigma, mode="nearest", truncate=4.0)  # noqa: E731
    np.testing.assert_allclose(sq, g(q, 2.0))
    np.testing.assert_allclose(sa, g(np.arctan2(s, c) / 2, 2.0))
    np.testing.assert_allclose(sw, g(w * 100.0, 1.0))
    const = np.full((10, 12), 0.3)
    cq, ca, cw = smooth_maps(const, np.zeros_like(const), np.ones_like(const), const)
    np.testing.assert_allclose(cq, 0.3)  # 'nearest' borders keep a constant map constant
    np.testing.assert_allclose(ca, math.pi / 4)
    np.testing.assert_allclose(cw, 0.3 * WIDTH_SCALE)


def peaks_map():
    q = np.zeros((100, 100))
    q[30, 30], q[30, 40], q[70, 70], q[50, 80] = 0.9, 0.8, 0.5, 0.3
    return q


def test_top_k_with_min_distance():
    q = peaks_map()
    angle, width = np.full_like(q, 0.25), np.full_like(q, 40.0)
    gs = decode_grasps(q, angle, width, max_grasps=5)
    # (30, 40) lies within 20 px of the stronger (30, 30); (50, 80) is within 20 px of the right border.
    assert [(g.y, g.x) for g in gs] == [(30, 30), (70, 70)]
    assert [g.quality for g in gs] == [0.9, 0.5]
    assert gs[0].angle == 0.25 and gs[0].width == 40 and gs[0].length == 20
    assert [tuple(p) for p in peak_positions(q, 5, min_distance=5)] == [(30, 30), (30, 40), (70, 70), (50, 80)]
    assert [tuple(p) for p in peak_positions(q, 2, min_distance=5)] == [(30, 30), (30, 40)]
    assert len(decode_grasps(q, angle, width, max_grasps=1)) == 1


def test_threshold_is_strict_and_border_excluded():
    q = peaks_map()
    assert [tuple(p) for p in peak_positions(q, 5, threshold=0.5)] == [(30, 30)]
    assert [tuple(p) for p in peak_positions(q, 5, threshold=0.49)] == [(30, 30), (70, 70)]
    assert peak_positions(q, 5, threshold=0.95).shape == (0, 2)
    assert peak_positions(np.zeros((50, 50)), 3).shape == (0, 2)
    edge = np.zeros((60, 60))
    edge[5, 30] = 1.0
    assert peak_positions(edge, 1).shape == (0, 2)
    assert [tuple(p) for p in peak_positions(edge, 1, exclude_border=False)] == [(5, 30)]
    assert [tuple(p) for p in peak_positions(edge, 1, min_distance=4)] == [(5, 30)]


def test_ties_broken_by_row_then_column():
    q = np.zeros((80, 80))
    q[50, 25] = q[25, 50] = q[25, 25] = 0.7
    assert [tuple(p) for p in peak_positions(q, 3, min_distance=10)] == [(25, 25), (25, 50), (50, 25)]
    plateau = np.zeros((80, 80))
    plateau[35:45, 30:40] = 0.6  # a flat top: one peak, its first pixel
    assert [tuple(p) for p in peak_positions(plateau, 5, min_distance=10)] == [(35, 30)]


def test_near_ties_within_the_quantum_go_to_the_lowest_row():
    from jaxgrasp.decode import TIE_QUANTUM

    q = np.zeros((80, 80))
    q[25, 25] = 0.7
    q[50, 50] = 0.7 + TIE_QUANTUM / 8  # higher only in bits that another CPU's rounding could change: a tie
    assert [tuple(p) for p in peak_positions(q, 2, min_distance=10)] == [(25, 25), (50, 50)]
    q[50, 50] = 0.7 + 2 * TIE_QUANTUM  # a real difference: the higher value wins
    assert [tuple(p) for p in peak_positions(q, 2, min_distance=10)] == [(50, 50), (25, 25)]
    # a near plateau (ripples below the quantum) is one plateau: its first pixel, as for an exact one
    plateau = np.zeros((80, 80))
    plateau[35:45, 30:40] = 0.6 + np.random.default_rng(0).uniform(0, TIE_QUANTUM / 8, (10, 10))
    plateau[40, 35] = 0.6 + 3 * TIE_QUANTUM
    assert [tuple(p) for p in peak_positions(plateau, 5, min_distance=10)] == [(40, 35)]
    plateau[40, 35] = 0.6
    assert [tuple(p) for p in peak_positions(plateau, 5, min_distance=10)] == [(35, 30)]


def test_reported_quality_is_clipped_but_peaks_still_ordered_by_it():
    q = np.zeros((80, 80))
    q[25, 25], q[50, 50], q[25, 55] = 1.2, 1.4, -0.1
    angle, width = np.zeros_like(q), np.full_like(q, 30.0)
    gs = decode_grasps(q, angle, width, max_grasps=3, min_distance=10)
    assert [(g.y, g.x) for g in gs] == [(50, 50), (25, 25)]  # the raw 1.4 beats 1.2; -0.1 is under the threshold
    assert [g.quality for g in gs] == [1.0, 1.0]


def test_bad_inputs_name_the_map():
    q = np.zeros((8, 8))
    with pytest.raises(ValueError, match="'cos'"):
        smooth_maps(q, np.zeros((2, 8, 8)), q, q)
    with pytest.raises(ValueError, match="differ"):
        smooth_maps(q, q, q, np.zeros((8, 9)))
    with pytest.raises(KeyError, match="'width'"):
        decode_maps({"quality": q, "cos": q, "sin": q})
    with pytest.raises(KeyError, match="angle_logits"):
        decode_maps({"quality": q, "width": q})
    with pytest.raises(ValueError, match="angle_logits"):
        decode_maps({"quality": q, "width": q, "angle_logits": np.zeros((8, 8, 18))})


def test_failure_diagnosis_separates_angle_from_placement():
    import math

    from jaxgrasp.grasp import Grasp, grasps_to_rectangles
    from jaxgrasp.training.evaluate import diagnose_grasp

    truth = Grasp(50, 40, 0.3, 30, 12)
    truths = grasps_to_rectangles([truth])
    assert diagnose_grasp(truth, truths) == {"angle_ok": True, "place_ok": True}
    turned = Grasp(50, 40, 0.3 + math.radians(60), 30, 12)  # right place, wrong angle
    assert diagnose_grasp(turned, truths) == {"angle_ok": False, "place_ok": True}
    beside = Grasp(50 + 14 * math.sin(0.3), 40 + 14 * math.cos(0.3), 0.3, 30, 12)  # off along the jaw axis
    assert diagnose_grasp(beside, truths) == {"angle_ok": True, "place_ok": False}


def test_mirrored_classes_negate_the_angle():
    m = mirrored_classes()
    assert m[0] == 0 and np.array_equal(m[m], np.arange(NUM_ANGLE_CLASSES))  # background stays, an involution
    assert (m[1], m[10], m[2], m[6]) == (1, 10, 18, 14)  # -90 = 90, 0, -80 -> 80, -40 -> 40 degrees


def test_flip_average_of_a_true_mirror_image_is_the_maps_themselves():
    rng = np.random.default_rng(2)
    q, c, s, w = rng.uniform(-1, 1, (4, 2, 10, 12, 1))
    regression = {"quality": q, "cos": c, "sin": s, "width": w}
    mirror = {"quality": q[:, :, ::-1], "cos": c[:, :, ::-1], "sin": -s[:, :, ::-1], "width": w[:, :, ::-1]}
    for key, value in flip_average(regression, mirror).items():
        np.testing.assert_allclose(value, regression[key], err_msg=key)
    logits = rng.normal(size=(2, 10, 12, NUM_ANGLE_CLASSES)) * 3
    mirror_logits = logits[:, :, ::-1][..., mirrored_classes()]
    got = flip_average({"angle_logits": logits}, {"angle_logits": mirror_logits})["angle_logits"]
    softmax = lambda x: np.exp(x) / np.exp(x).sum(-1, keepdims=True)  # noqa: E731
    np.testing.assert_allclose(softmax(got), softmax(logits), rtol=1e-12)
    # an unmirrored second pass is averaged in: a constant angle of 30 degrees and its mirror give sin 0
    const = np.full((1, 4, 4), 0.5)
    mixed = flip_average({"sin": const, "cos": const}, {"sin": const, "cos": const})
    np.testing.assert_allclose(mixed["sin"], 0.0)
    np.testing.assert_allclose(mixed["cos"], 0.5)


def test_flip_average_is_the_float64_mean_and_the_log_of_the_mean_probabilities():
    """The average is taken in float64 whatever the maps' dtype (a float32 sum loses the bits the tie rule
    reads), and the class logits come out as the log of the averaged probabilities (a softmax of them is the
    average, and so is their exp), also for logits far from 0: a pixel 800 above, an image 1000 below."""
    rng = np.random.default_rng(4)
    maps = {k: rng.uniform(0, 1, (2, 6, 7, 1)).astype(np.float32) for k in ("quality", "cos", "sin", "width")}
    mirror = {k: rng.uniform(0, 1, (2, 6, 7, 1)).astype(np.float32) for k in maps}
    out = flip_average(maps, mirror)
    for k, v in out.items():
        b = np.asarray(mirror[k], np.float64)[:, :, ::-1]
        want = (np.asarray(maps[k], np.float64) + (-b if k == "sin" else b)) / 2
        assert v.dtype == np.float64 and np.array_equal(v, want), k
    logits, other = rng.normal(size=(2, 2, 6, 7, NUM_ANGLE_CLASSES)) * 3

    def softmax(x):
        e = np.exp(x - x.max(-1, keepdims=True))
        return e / e.sum(-1, keepdims=True)

    want = (softmax(logits) + softmax(other)[:, :, ::-1][..., mirrored_classes()]) / 2
    far, other_far = logits.copy(), other.copy()
    far[0, 0, 0] += 800.0  # a softmax does not change when a pixel's logits all move together
    far[1] -= 1000.0
    other_far[0, 3, 2] -= 900.0
    for a, b in ((logits, other), (far, other_far)):
        got = flip_average({"angle_logits": a}, {"angle_logits": b})["angle_logits"]
        assert np.isfinite(got).all()
        np.testing.assert_allclose(np.exp(got), want, rtol=1e-12, atol=0)
    # float32 logits (the network's), each pass alone: their softmax is taken in float64 too
    f32, o32 = logits.astype(np.float32), other.astype(np.float32)
    mirrored32 = softmax(o32.astype(np.float64))[:, :, ::-1][..., mirrored_classes()]
    want32 = (softmax(f32.astype(np.float64)) + mirrored32) / 2
    for a, b in ((f32, o32.astype(np.float64)), (f32.astype(np.float64), o32)):
        got = flip_average({"angle_logits": a}, {"angle_logits": b})["angle_logits"]
        np.testing.assert_allclose(np.exp(got), want32, rtol=1e-12, atol=0)


@pytest.mark.parametrize("input_size, crop_size, expected", [
    (300, 300, 20), (300, None, 20), (224, 224, 20), (64, 200, 6), (96, 240, 8), (33, 100, 7), (128, 320, 8),
    (8, 600, 1)])
def test_decode_distance_is_gg_cnns_20_px_at_300_scaled_to_the_input(input_size, crop_size, expected):
    from jaxgrasp.decode import decode_distance

    assert decode_distance(input_size, crop_size) == expected


def test_decode_grasps_defaults_are_gg_cnns():
    """One grasp, peaks more than 20 px apart, quality strictly above 0.2, none within 20 px of the border."""
    q = np.zeros((100, 100))
    q[40, 40], q[40, 61], q[19, 70], q[70, 70] = 0.9, 0.8, 0.95, 0.2
    angle, width = np.zeros_like(q), np.full_like(q, 30.0)
    at = lambda grasps: [(g.y, g.x) for g in grasps]  # noqa: E731
    assert at(decode_grasps(q, angle, width)) == [(40, 40)]  # the 0.95 at row 19 is in the border
    assert at(decode_grasps(q, angle, width, max_grasps=5)) == [(40, 40), (40, 61)]  # 21 px apart: both
    assert at(decode_grasps(q, angle, width, max_grasps=5, exclude_border=False)) == [(19, 70), (40, 40), (40, 61)]
    assert at(decode_grasps(q, angle, width, max_grasps=5, exclude_border=True)) == [(40, 40), (40, 61)]


def test_decode_grasps_names_the_map_of_a_bad_shape():
    good, bad = np.zeros((8, 8)), np.zeros((2, 8, 8))
    for name, maps in (("quality", (bad, good, good)), ("angle", (good, bad, good)), ("width", (good, good, bad))):
        with pytest.raises(ValueError, match=rf"^map '{name}': expected shape \(H, W\) or \(H, W, 1\)"):
            decode_grasps(*maps)
    with pytest.raises(ValueError, match=r"^maps differ in shape: quality \(8, 8\), angle \(8, 9\), width \(8, 8\)$"):
        decode_grasps(good, np.zeros((8, 9)), good)


def test_reported_quality_is_clipped_below_too():
    """With the threshold off (the robot tests' -inf), a negative peak is reported as quality 0."""
    q = np.full((60, 60), -0.5)
    q[30, 30] = -0.1
    (g,) = decode_grasps(q, np.zeros_like(q), np.full_like(q, 30.0), threshold=-np.inf)
    assert (g.y, g.x, g.quality) == (30, 30, 0.0)


def test_foreground_probability_is_float64_and_stable_far_from_0():
    rng = np.random.default_rng(5)
    logits = (rng.normal(size=(2, 5, 6, NUM_ANGLE_CLASSES)) * 4).astype(np.float32)
    wide = logits.astype(np.float64)
    e = np.exp(wide - wide.max(-1, keepdims=True))
    want = e[..., 1:].sum(-1) / e.sum(-1)
    got = foreground_probability(logits)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)  # computed in float64, not in the input's float32
    far = wide.copy()
    far[0, 0, 0] += 800.0  # a pixel's logits all moved together: the same probabilities
    far[1] -= 1000.0
    np.testing.assert_allclose(foreground_probability(far), want, rtol=1e-12, atol=0)


def test_decode_maps_defaults_and_width_scale():
    """decode_maps' defaults are decode_grasps' (GG-CNN's), and its width_scale reaches the width."""
    q = np.zeros((100, 100))
    q[60, 40], q[60, 61], q[19, 85] = 10.0, 9.5, 12.0  # smoothed: tops of 0.40, 0.38 and 0.48, 21 px apart
    maps = {"quality": q, "cos": np.ones_like(q), "sin": np.zeros_like(q), "width": np.full_like(q, 0.2)}
    at = lambda grasps: [(g.y, g.x) for g in grasps]  # noqa: E731
    assert at(decode_maps(maps)) == [(60, 40)]
    assert at(decode_maps(maps, max_grasps=5)) == [(60, 40), (60, 61)]
    assert at(decode_maps(maps, max_grasps=5, exclude_border=False)) == [(19, 85), (60, 40), (60, 61)]
    assert decode_maps(maps)[0].width == pytest.approx(0.2 * WIDTH_SCALE, abs=1e-9)
    assert decode_maps(maps, width_scale=75.0)[0].width == pytest.approx(15.0, abs=1e-9)


def test_grasp_maps_errors_name_what_is_missing():
    q = np.zeros((8, 8))
    with pytest.raises(ValueError, match=r"map 'width': expected shape"):
        decode_maps({"width": np.zeros((2, 8, 8)), "angle_logits": np.zeros((8, 8, NUM_ANGLE_CLASSES))})
    with pytest.raises(KeyError, match=r"decode_maps: maps lack 'quality' \(have \['cos', 'sin', 'width'\]\)"):
        decode_maps({"cos": q, "sin": q, "width": q})
    with pytest.raises(KeyError, match=r"maps need 'cos' and 'sin' or 'angle_logits' \(have \['cos', 'quality'"):
        decode_maps({"quality": q, "cos": q, "width": q})


def test_every_map_is_named_in_its_error_and_the_key_is_float64():
    from jaxgrasp.decode import quality_key

    good, bad = np.zeros((8, 8)), np.zeros((2, 8, 8))
    for i, name in enumerate(("quality", "cos", "sin", "width")):
        maps = [good] * 4
        maps[i] = bad
        with pytest.raises(ValueError, match=rf"^map '{name}': expected shape"):
            smooth_maps(*maps)
    with pytest.raises(ValueError, match=r"^map 'quality': expected shape"):
        peak_positions(bad)
    key = quality_key(np.array([0.5, 0.75], np.float32))
    assert key.dtype == np.float64 and list(key) == [2.0**23, 0.75 * 2.0**24]


def test_peak_positions_defaults_are_gg_cnns():
    q = np.zeros((100, 100))
    q[60, 40], q[60, 61], q[19, 85] = 0.9, 0.8, 0.95
    assert [tuple(p) for p in peak_positions(q)] == [(60, 40)]  # one; the 0.95 at row 19 is in the border
    assert [tuple(p) for p in peak_positions(q, 5)] == [(60, 40), (60, 61)]  # 21 px apart: both, at 20 px


def test_the_window_is_2d_plus_1_and_peaks_exactly_d_apart_are_one():
    """A falling chain 10 px apart (d = 10): each link sees the higher one beside it in its 21-px window, so
    only the top and the link 11 px past the last are peaks; two equal peaks exactly d apart give one."""
    q = np.zeros((100, 100))
    q[50, 30], q[50, 40], q[50, 50], q[50, 61] = 0.9, 0.8, 0.7, 0.6
    assert [tuple(p) for p in peak_positions(q, 5, min_distance=10)] == [(50, 30), (50, 61)]
    equal = np.zeros((100, 100))
    equal[50, 40] = equal[50, 50] = 0.7
    assert [tuple(p) for p in peak_positions(equal, 5, min_distance=10)] == [(50, 40)]
    equal[50, 51], equal[50, 50] = 0.7, 0.0
    assert [tuple(p) for p in peak_positions(equal, 5, min_distance=10)] == [(50, 40), (50, 51)]


def test_min_distance_0_and_1_and_the_positions_dtype():
    q = np.zeros((20, 20))
    q[0, 5], q[10, 10], q[10, 11], q[12, 4] = 0.95, 0.9, 0.8, 0.7
    # d = 0: every pixel is its own window; the border (0 px) excludes nothing
    assert [tuple(p) for p in peak_positions(q, 3, min_distance=0)] == [(0, 5), (10, 10), (10, 11)]
    # d = 1: (10, 11) sees (10, 10); the 1-px border excludes row 0
    assert [tuple(p) for p in peak_positions(q, 3, min_distance=1)] == [(10, 10), (12, 4)]
    assert peak_positions(q, 3, min_distance=1).dtype == np.int64
    assert peak_positions(np.zeros((20, 20)), 3).dtype == np.int64  # also when there is none
    with pytest.raises(ValueError, match=r"^min_distance must be >= 0, got -1$"):
        peak_positions(q, 1, min_distance=-1)


def test_smoothing_is_float64_whatever_the_maps_dtype():
    rng = np.random.default_rng(6)
    maps = [rng.uniform(0, 1, (12, 14)).astype(np.float32) for _ in range(4)]
    got = smooth_maps(*maps)
    want = smooth_maps(*(m.astype(np.float64) for m in maps))
    for g, w in zip(got, want):
        assert g.dtype == np.float64 and np.array_equal(g, w)
