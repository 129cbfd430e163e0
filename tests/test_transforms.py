"""jaxgrasp.data.transforms: one affine moves pixels and rectangles together; crops, channels, augmentation."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

from jaxgrasp.data.config import PipelineConfig
from jaxgrasp.data.depth import normalise_depth
from jaxgrasp.data.sample import GraspSample
from jaxgrasp.data.transforms import (
    NO_AUGMENTATION,
    crop_centre,
    draw_augmentation,
    empty_record,
    region_to_output,
    rotation,
    sample_matrix,
    transform_sample,
    warp_image,
    warp_points,
)
from jaxgrasp.grasp import Grasp, render_grasp_maps, wrap_angle

H, W = 96, 128


def make_sample(seed=0, n=3, h=H, w=W, rgb=True, depth=True, object_ids=False, rects=None):
    rng = np.random.default_rng(seed)
    if rects is None:
        rects = np.stack([Grasp(w / 2 + rng.uniform(-15, 15), h / 2 + rng.uniform(-15, 15), rng.uniform(-1.5, 1.5),
                                rng.uniform(24, 40), rng.uniform(6, 10)).to_rectangle() for _ in range(n)])
    return GraspSample(
        name=f"mem{seed}", rectangles=rects,
        rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8) if rgb else None,
        depth=(0.6 + 0.1 * rng.random((h, w))).astype(np.float32) if depth else None,
        object_ids=np.arange(len(rects), dtype=np.int64) + 10 if object_ids else None)


def config(**kw):
    base = dict(input_size=64, use_depth=True, use_rgb=True, rotate="none", zoom_range=(1.0, 1.0), flip=False,
                max_rectangles=8)
    base.update(kw)
    return PipelineConfig(**base)


def test_warp_moves_a_pixel_where_warp_points_moves_its_coordinates():
    rng = np.random.default_rng(1)
    for _ in range(20):
        m = sample_matrix((rng.uniform(50, 78), rng.uniform(40, 56)), 64, int(rng.integers(48, 80)),
                          rotation_deg=rng.uniform(-180, 180), zoom=rng.uniform(0.6, 1.0),
                          flip_horizontal=bool(rng.integers(2)), flip_vertical=bool(rng.integers(2)))
        image = np.zeros((H, W), np.float32)
        x, y = int(rng.integers(50, 78)), int(rng.integers(40, 56))
        image[y, x] = 1.0
        out = warp_image(image, m, (80, 80), interpolation=cv2.INTER_LINEAR)
        # bilinear spreads the dot over <= 4 pixels: its weighted mean is where the point went
        ys, xs = np.nonzero(out)
        if out.sum() < 0.2:  # the dot is spread thinly under magnification; the centroid still holds
            continue
        centroid = np.array([np.average(xs, weights=out[ys, xs]), np.average(ys, weights=out[ys, xs])])
        expected = warp_points([x, y], m)
        assert np.allclose(centroid, expected, atol=0.6), (centroid, expected)


def test_resize_maps_region_edges_onto_output_edges():
    m = region_to_output((49.5, 29.5), 100, 50)  # region x 0..99 (edges -0.5..99.5) onto 0..49
    assert np.allclose(warp_points([[-0.5, -20.5], [99.5, 79.5]], m), [[-0.5, -0.5], [49.5, 49.5]])
    ramp = np.tile(np.arange(100, dtype=np.float32), (60, 1))
    out = warp_image(ramp, m, (50, 50))
    assert np.allclose(out[0], cv2.resize(ramp, (50, 60), interpolation=cv2.INTER_LINEAR)[0], atol=1e-3)


def test_rotation_is_anticlockwise_on_screen_and_adds_to_grasp_angle():
    assert np.allclose(warp_points([1.0, 0.0], rotation(90)), [0.0, -1.0])  # right -> up
    g = Grasp(60, 50, 0.3, 30, 10)
    for deg in (17.0, 90.0, -135.0):
        m = sample_matrix((64.0, 48.0), 64, 64, rotation_deg=deg)
        moved = Grasp.from_rectangle(warp_points(g.to_rectangle(), m))
        assert math.isclose(moved.angle, wrap_angle(0.3 + math.radians(deg)), abs_tol=1e-9)
        assert math.isclose(moved.width, 30, rel_tol=1e-9) and math.isclose(moved.length, 10, rel_tol=1e-9)


def _closing_angle_through(matrix, theta):
    """Angle of the closing direction d = (cos t, -sin t) after the linear part of `matrix`."""
    d = matrix[:2, :2] @ np.array([math.cos(theta), -math.sin(theta)])
    return wrap_angle(math.atan2(-d[1], d[0]))


@pytest.mark.parametrize("params", [
    dict(rotation_deg=0.0), dict(rotation_deg=33.0), dict(rotation_deg=-90.0), dict(rotation_deg=180.0),
    dict(flip_horizontal=True), dict(flip_vertical=True), dict(rotation_deg=25.0, flip_horizontal=True),
    dict(rotation_deg=-70.0, zoom=0.6, flip_vertical=True), dict(zoom=0.5),
])
def test_maps_of_warped_rectangles_equal_warped_maps_of_the_original(params):
    """Labels follow pixels: quality of the moved rectangles == the original quality map moved by the same
    matrix (up to boundary pixels), and the cos/sin maps carry the closing direction moved by that matrix."""
    rects = np.stack([Grasp(64 + dx, 48 + dy, t, 45, 9).to_rectangle()
                      for dx, dy, t in ((-18, -8, 0.4), (14, 10, -1.1), (2, -14, 1.45))])
    size = 80
    m = sample_matrix((63.5, 47.5), 72, size, **params)
    original = render_grasp_maps(rects, (H, W))["quality"]
    warped = warp_image(original, m, (size, size), interpolation=cv2.INTER_NEAREST)
    maps = render_grasp_maps(warp_points(rects, m), (size, size))
    a, b = warped > 0.5, maps["quality"] > 0.5
    assert b.sum() > 100
    assert (a & b).sum() / (a | b).sum() > 0.85
    band = cv2.dilate(b.astype(np.uint8), np.ones((5, 5))) & ~cv2.erode(b.astype(np.uint8), np.ones((5, 5)))
    assert not np.any((a ^ b) & (band == 0)), "labels and pixels disagree away from the rectangle edges"
    # orientation: each moved rectangle's interior carries cos/sin of twice its pixels' closing direction
    for r in rects:
        own = render_grasp_maps(warp_points(r[None], m), (size, size))
        inside = own["quality"] > 0.5
        t = _closing_angle_through(m, Grasp.from_rectangle(r).angle)
        assert inside.any()
        assert np.allclose(own["cos"][inside], math.cos(2 * t), atol=1e-5)
        assert np.allclose(own["sin"][inside], math.sin(2 * t), atol=1e-5)


def test_centre_crop_is_gg_cnn_window_and_depth_is_normalised_on_it():
    s = make_sample(h=480, w=640)
    cfg = config(input_size=300, use_rgb=True)
    rec = transform_sample(s, cfg, None, augment=False)
    assert crop_centre((480, 640), 300) == (170 + 149.5, 90 + 149.5)  # GG-CNN: top-left (170, 90)
    window = s.depth[90:390, 170:470]
    assert rec["image"].shape == (300, 300, 4) and rec["image"].dtype == np.float32
    assert np.allclose(rec["image"][..., 0], normalise_depth(window), atol=1e-6)
    rgb = s.rgb[90:390, 170:470].astype(np.float32) / 255
    assert np.allclose(rec["image"][..., 1:], rgb - rgb.mean(), atol=1e-6)


@pytest.mark.parametrize("use_depth,use_rgb,channels", [(True, False, 1), (False, True, 3), (True, True, 4)])
def test_channels_follow_use_depth_and_use_rgb(use_depth, use_rgb, channels):
    rec = transform_sample(make_sample(), config(use_depth=use_depth, use_rgb=use_rgb), None, augment=False)
    assert rec["image"].shape == (64, 64, channels)
    assert {k: v.shape for k, v in rec.items()} == {k: v.shape for k, v in
                                                   empty_record(config(use_depth=use_depth, use_rgb=use_rgb)).items()}


def test_missing_channel_is_an_error_naming_the_sample():
    with pytest.raises(ValueError, match="mem0.*no rgb"):
        transform_sample(make_sample(rgb=False), config(use_rgb=True), None, augment=False)


def test_label_centre_crop_is_placed_by_the_labels_and_clamped_to_the_frame():
    rects = np.stack([Grasp(110, 20, 0.0, 20, 8).to_rectangle(), Grasp(100, 30, 0.0, 20, 8).to_rectangle()])
    assert crop_centre((H, W), 64, rects, "centre") == ((W - 64) // 2 + 31.5, (H - 64) // 2 + 31.5)
    # anchor (105, 25): x clamped to the right edge (W - 64), y clamped to the top (0)
    assert crop_centre((H, W), 64, rects, "label-centre") == (W - 64 + 31.5, 31.5)
    assert crop_centre((H, W), 64, rects[:0], "label-centre") == crop_centre((H, W), 64)
    # unclamped: top-left = int(mean corner) - size // 2, as GG-CNN's _get_crop_attrs
    inner = np.stack([Grasp(70.2, 50.9, 0.3, 20, 8).to_rectangle(), Grasp(71.0, 51.0, -0.3, 20, 8).to_rectangle()])
    assert crop_centre((H, W), 32, inner, "label-centre") == (70 - 16 + 15.5, 50 - 16 + 15.5)
    with pytest.raises(ValueError, match="crop policy"):
        crop_centre((H, W), 64, rects, "middle")


def test_crop_size_resizes_the_crop_and_its_rectangles():
    s = make_sample(h=480, w=640, rects=Grasp(320, 240, 0.5, 60, 20).to_rectangle()[None])
    rec = transform_sample(s, config(input_size=64, crop_size=96), None, augment=False)
    g = Grasp.from_rectangle(rec["rectangles"][0])
    assert math.isclose(g.width, 60 * 64 / 96, rel_tol=1e-6) and math.isclose(g.angle, 0.5, abs_tol=1e-6)
    assert math.isclose(g.x, 31.5 + (320 - 319.5) * 64 / 96, abs_tol=1e-5)


def test_zoom_magnifies_like_gg_cnn():
    g = Grasp(64, 48, 0.0, 20, 8).to_rectangle()
    m = sample_matrix((63.5, 47.5), 64, 64, zoom=0.5)  # keep the central 32 px, resized to 64
    assert math.isclose(Grasp.from_rectangle(warp_points(g, m)).width, 40, rel_tol=1e-9)


def test_rectangles_are_padded_to_k_with_ids_and_those_outside_dropped():
    rects = np.stack([Grasp(64 + dx, 48, 0.0, 20, 8).to_rectangle() for dx in (0, 5, 10, -60)])
    s = make_sample(rects=rects, object_ids=True)
    rec = transform_sample(s, config(input_size=64, max_rectangles=6), None, augment=False)
    assert rec["num_rectangles"] == 3  # the fourth's centre lies left of the crop
    assert rec["rectangles"].shape == (6, 4, 2) and rec["rectangles"].dtype == np.float32
    assert np.all(rec["rectangles"][3:] == 0)
    assert rec["object_ids"].tolist() == [10, 11, 12, -1, -1, -1]
    rec = transform_sample(s, config(input_size=64, max_rectangles=2), None, augment=False)
    assert rec["num_rectangles"] == 2 and rec["object_ids"].tolist() == [10, 11]


def test_augmentation_draws_follow_the_rng_and_the_config():
    cfg = config(rotate="90", zoom_range=(0.5, 1.0), flip=True, contrast=0.3)
    draws = [draw_augmentation(np.random.default_rng(i), cfg) for i in range(200)]
    assert {d["rotation_deg"] for d in draws} == {0.0, 90.0, 180.0, 270.0}
    assert all(0.5 <= d["zoom"] <= 1.0 and 0.7 <= d["contrast"] <= 1.3 for d in draws)
    assert 50 < sum(d["flip_horizontal"] for d in draws) < 150
    assert draw_augmentation(np.random.default_rng(3), cfg) == draws[3]
    rnd = [draw_augmentation(np.random.default_rng(i), config(rotate="random", max_rotation_deg=30))["rotation_deg"]
           for i in range(100)]
    assert all(-30 <= a <= 30 for a in rnd) and len(set(rnd)) == 100
    plain = draw_augmentation(np.random.default_rng(0), config())
    assert plain["rotation_deg"] == 0 and plain["zoom"] == 1 and not plain["flip_horizontal"]


def test_augmented_record_is_a_function_of_the_rng():
    cfg = config(rotate="random", zoom_range=(0.6, 1.0), flip=True, noise_std=0.01, contrast=0.2)
    s = make_sample()
    a = transform_sample(s, cfg, np.random.default_rng(5), augment=True)
    b = transform_sample(s, cfg, np.random.default_rng(5), augment=True)
    c = transform_sample(s, cfg, np.random.default_rng(6), augment=True)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not np.array_equal(a["image"], c["image"])


def test_noise_and_contrast_change_only_what_they_should():
    s = make_sample()
    clean = transform_sample(s, config(), None, augment=False)["image"]
    cfg = dataclasses.replace(config(), noise_std=0.05)
    noisy = transform_sample(s, cfg, np.random.default_rng(0), augment=True)["image"]
    assert 0.03 < np.std(noisy - clean) < 0.07
    cfg = config(contrast=0.5)
    rec = transform_sample(s, cfg, np.random.default_rng(0), augment=True)
    factor = draw_augmentation(np.random.default_rng(0), cfg)["contrast"]
    assert np.allclose(rec["image"][..., 1:], clean[..., 1:] * factor, atol=1e-6)
    assert np.allclose(rec["image"][..., 0], clean[..., 0])  # depth untouched by contrast


def test_colour_jitter_moves_only_rgb_and_keeps_the_earlier_draws():
    s = make_sample()
    plain = config()
    jittered = config(saturation=0.5, colour=0.2)
    for i in range(5):  # the geometric and contrast draws do not move when colour jitter is switched on
        a, b = draw_augmentation(np.random.default_rng(i), plain), draw_augmentation(np.random.default_rng(i), jittered)
        assert {k: a[k] for k in NO_AUGMENTATION if k not in ("saturation", "colour_gain")} == \
            {k: b[k] for k in NO_AUGMENTATION if k not in ("saturation", "colour_gain")}
        assert a["saturation"] == 1.0 and a["colour_gain"] == (1.0, 1.0, 1.0)
        assert 0.5 <= b["saturation"] <= 1.5 and all(0.8 <= g <= 1.2 for g in b["colour_gain"])
    clean = transform_sample(s, plain, None, augment=False)["image"]
    rec = transform_sample(s, jittered, np.random.default_rng(0), augment=True)["image"]
    assert np.array_equal(rec[..., 0], clean[..., 0])  # depth untouched
    assert not np.allclose(rec[..., 1:], clean[..., 1:], atol=1e-3)
    assert abs(float(rec[..., 1:].mean())) < 1e-5  # still mean-free, like every RGB input
    grey = config(saturation=0.999)  # factor in [0.001, 1.999]; draw one near 0 and check it greys the image
    rng_seed = next(i for i in range(200) if draw_augmentation(np.random.default_rng(i), grey)["saturation"] < 0.05)
    out = transform_sample(s, grey, np.random.default_rng(rng_seed), augment=True)["image"][..., 1:]
    assert float(np.abs(out - out.mean(axis=-1, keepdims=True)).max()) < 0.05  # channels nearly equal
    evaluation = jittered.for_evaluation()
    assert evaluation.saturation == 0 and evaluation.colour == 0
    with pytest.raises(ValueError, match="saturation"):
        config(saturation=1.5)


def test_clamp_box_gives_a_replicate_padded_crop():
    image = np.arange(H * W, dtype=np.float32).reshape(H, W)
    box = (20, 10, 59, 49)  # a 40x40 crop
    m = region_to_output((39.5, 29.5), 60, 60)  # the crop plus 10 px a side, same scale
    out = warp_image(image, m, (60, 60), interpolation=cv2.INTER_NEAREST, clamp_box=box)
    crop = image[10:50, 20:60]
    assert np.array_equal(out, cv2.copyMakeBorder(crop, 10, 10, 10, 10, cv2.BORDER_REPLICATE))
