"""Grasp geometry: rectangle conversion, rotated IoU, the rectangle metric, angle classes, target maps."""

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxgrasp.grasp import (
    BACKGROUND_CLASS,
    NUM_ANGLE_CLASSES,
    WIDTH_SCALE,
    Grasp,
    angle_to_class,
    class_to_angle,
    grasp_correct,
    grasps_to_rectangles,
    rectangle_angles,
    rectangle_iou,
    rectangle_iou_many,
    rectangles_to_grasps,
    render_grasp_maps,
)

SETTINGS = settings(max_examples=150, deadline=None)

coord = st.floats(-200, 200)
size = st.floats(2, 120)
# atan2 may round an angle within an ulp of pi/2 up to pi/2, which wraps to -pi/2 (corners rotated by two).
angle_in_range = st.floats(-math.pi / 2, math.pi / 2 - 1e-9)
grasps = st.builds(Grasp, coord, coord, st.floats(-10, 10), size, size)


def square(half=1.0, cx=0.0, cy=0.0):
    return np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) + [cx, cy]


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def rotate(rect, theta, about=(0.0, 0.0), shift=(0.0, 0.0)):
    c, s = math.cos(theta), math.sin(theta)
    m = np.array([[c, -s], [s, c]])
    return (rect - about) @ m.T + about + shift


# ------------------------------------------------------------------------------------ Grasp <-> rect


def test_to_rectangle_follows_the_convention():
    g = Grasp(x=100, y=50, angle=math.radians(30), width=40, length=20)
    p = g.to_rectangle()
    assert p.shape == (4, 2)
    np.testing.assert_allclose(p.mean(axis=0), [100, 50])
    e01, e12 = p[1] - p[0], p[2] - p[1]
    assert np.hypot(*e01) == pytest.approx(40)
    assert np.hypot(*e12) == pytest.approx(20)
    # 30 degrees anti-clockwise on screen: p1 is right of and *above* p0 (smaller row).
    assert e01[0] > 0 and e01[1] < 0
    assert math.atan2(-e01[1], e01[0]) == pytest.approx(math.radians(30))
    assert abs(np.dot(e01, e12)) < 1e-9


@SETTINGS
@given(grasps)
def test_grasp_rectangle_grasp_round_trip(g):
    back = Grasp.from_rectangle(g.to_rectangle())
    assert -math.pi / 2 <= g.angle < math.pi / 2
    assert (back.x, back.y, back.width, back.length) == pytest.approx((g.x, g.y, g.width, g.length), abs=1e-9)
    # Compare angles on the circle of period pi so -pi/2 and pi/2 - eps count as close.
    assert abs((back.angle - g.angle + math.pi / 2) % math.pi - math.pi / 2) < 1e-9


@SETTINGS
@given(coord, coord, angle_in_range, size, size)
def test_rectangle_grasp_rectangle_round_trip(x, y, theta, w, jaw):
    rect = Grasp(x, y, theta, w, jaw).to_rectangle()
    back = Grasp.from_rectangle(rect).to_rectangle()
    np.testing.assert_allclose(back, rect, atol=1e-9)


def test_other_corner_orders_give_the_same_points_reordered():
    rect = Grasp(10, 20, 0.4, 30, 12).to_rectangle()
    rotated_by_two = rect[[2, 3, 0, 1]]  # p0->p1 points the other way (angle outside the range)
    np.testing.assert_allclose(Grasp.from_rectangle(rotated_by_two).to_rectangle(), rect, atol=1e-9)
    mirrored = rect[::-1]  # opposite winding, p0->p1 still the closing direction
    g = Grasp.from_rectangle(mirrored)
    assert g.width == pytest.approx(30) and g.length == pytest.approx(12)
    np.testing.assert_allclose(g.to_rectangle(), mirrored[::-1], atol=1e-9)


def test_grasp_wraps_angle_and_stores_floats():
    g = Grasp(np.float32(1), np.int64(2), math.pi / 2, np.float64(3), 4, quality=np.float32(0.5))
    assert g.angle == pytest.approx(-math.pi / 2)
    assert all(type(v) is float for v in (g.x, g.y, g.angle, g.width, g.length, g.quality))
    assert Grasp(0, 0, 0.3 + 5 * math.pi, 1, 1).angle == pytest.approx(0.3)
    assert Grasp(0, 0, 0.3, 1, 1).angle == 0.3  # in range: untouched
    assert hash(Grasp(0, 0, 0.3, 1, 1)) == hash(Grasp(0, 0, 0.3, 1, 1))


def test_from_rectangle_of_a_non_rectangular_quad_uses_centroid_and_edges():
    quad = np.array([[0, 0], [10, 0], [11, 4], [0, 3]], dtype=float)
    g = Grasp.from_rectangle(quad, quality=0.7)
    assert (g.x, g.y) == pytest.approx((5.25, 1.75))
    assert g.width == pytest.approx(10) and g.length == pytest.approx(math.hypot(1, 4))
    assert g.angle == 0.0 and g.quality == 0.7
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        Grasp.from_rectangle(np.zeros((3, 2)))


def test_many_helpers():
    gs = [Grasp(1, 2, 0.1, 10, 5), Grasp(30, 40, -1.2, 20, 8)]
    rects = grasps_to_rectangles(gs)
    assert rects.shape == (2, 4, 2)
    np.testing.assert_allclose(rects[1], gs[1].to_rectangle())
    back = rectangles_to_grasps(rects)
    assert [b.angle for b in back] == pytest.approx([g.angle for g in gs])
    assert grasps_to_rectangles([]).shape == (0, 4, 2)
    assert rectangles_to_grasps(np.zeros((0, 4, 2))) == []


def test_real_cornell_rectangles(real_data):
    lines = (real_data / "cornell" / "01" / "pcd0100cpos.txt").read_text().split("\n")
    pts = np.array([[float(v) for v in ln.split()] for ln in lines if ln.strip()]).reshape(-1, 4, 2)
    for r in pts:
        g = Grasp.from_rectangle(r)
        # The file's corners are close to rectangular and wound like to_rectangle.
        assert rectangle_iou(g.to_rectangle(), r) > 0.9
        assert np.abs(g.to_rectangle() - r).max() < 5


# ------------------------------------------------------------------------------------------------ IoU


def test_iou_hand_cases():
    sq = square(1.0)
    assert rectangle_iou(sq, sq) == pytest.approx(1.0)
    assert rectangle_iou(sq, sq + 5) == 0.0
    assert rectangle_iou(sq, sq + [2, 0]) == 0.0  # touching edge
    assert rectangle_iou(box(0, 0, 2, 1), box(1, 0, 3, 1)) == pytest.approx(1 / 3)
    assert rectangle_iou(box(0, 0, 4, 4), box(1, 1, 2, 2)) == pytest.approx(1 / 16)  # containment
    assert rectangle_iou(box(0, 0, 4, 1), box(0, 0, 1, 4)) == pytest.approx(1 / 7)  # a cross
    # The square and itself rotated 45 degrees: the intersection is a regular octagon,
    # area 4 - 4 * (2 - sqrt2)^2 / 2 = 8 (sqrt2 - 1), i.e. a fraction 2 sqrt2 - 2 of the square,
    # union 8 - 8 (sqrt2 - 1); IoU = (sqrt2 - 1) / (2 - sqrt2) = 1 / sqrt2.
    rot = rotate(sq, math.pi / 4)
    iou = rectangle_iou(sq, rot)
    assert iou == pytest.approx(1 / math.sqrt(2), abs=1e-12)
    inter = 2 * 4 * iou / (1 + iou)
    assert inter / 4 == pytest.approx(2 * math.sqrt(2) - 2, abs=1e-12)


def test_iou_either_winding_and_degenerate():
    a, b = box(0, 0, 2, 1), box(1, 0, 3, 1)
    for x in (a, a[::-1]):
        for y in (b, b[::-1]):
            assert rectangle_iou(x, y) == pytest.approx(1 / 3)
            assert rectangle_iou_many(x, y[None])[0] == pytest.approx(1 / 3)
    flat = box(0, 0, 2, 0)
    assert rectangle_iou(flat, flat) == 0.0
    assert rectangle_iou_many(flat, flat[None])[0] == 0.0
    assert rectangle_iou_many(a, np.zeros((0, 4, 2))).shape == (0,)


def test_iou_many_hand_cases():
    sq = square(1.0)
    far = box(1e4, 1e4, 1.2e4, 1.3e4)  # a huge, distant rectangle must not loosen the others' tolerances
    bs = np.stack([sq, sq + 5, rotate(sq, math.pi / 4), box(0, 0, 1, 1), sq[[2, 3, 0, 1]], far])
    np.testing.assert_allclose(rectangle_iou_many(sq, bs), [1, 0, 1 / math.sqrt(2), 0.25, 1, 0], atol=1e-12)
    poking = box(0.5, 0.5, 1.01, 1.01)  # one corner 0.01 outside the square: not part of the intersection
    assert rectangle_iou_many(sq, np.stack([poking, far]))[0] == pytest.approx(rectangle_iou(sq, poking), abs=1e-12)


@SETTINGS
@given(grasps, grasps)
def test_iou_symmetric_and_bounded(ga, gb):
    a, b = ga.to_rectangle(), gb.to_rectangle()
    iou = rectangle_iou(a, b)
    assert 0.0 <= iou <= 1.0 + 1e-12
    assert iou == pytest.approx(rectangle_iou(b, a), abs=1e-9)


@SETTINGS
@given(grasps, st.floats(-40, 40), st.floats(-40, 40), st.floats(-math.pi, math.pi), coord, coord)
def test_iou_invariant_under_shared_rotation_and_shift(ga, dx, dy, theta, sx, sy):
    a = ga.to_rectangle()
    b = Grasp(ga.x + dx, ga.y + dy, ga.angle + theta, ga.length + 5, ga.width + 3).to_rectangle()
    ra = rotate(a, theta, about=(ga.x, ga.y), shift=(sx, sy))
    rb = rotate(b, theta, about=(ga.x, ga.y), shift=(sx, sy))
    assert rectangle_iou(ra, rb) == pytest.approx(rectangle_iou(a, b), abs=1e-9)


@SETTINGS
@given(grasps, st.lists(grasps, min_size=1, max_size=6), st.booleans())
def test_iou_many_agrees_with_clipping(ga, gbs, near):
    a = ga.to_rectangle()
    if near:  # make overlaps likely
        gbs = [Grasp(ga.x + g.x / 20, ga.y + g.y / 20, g.angle, g.width, g.length) for g in gbs]
    bs = grasps_to_rectangles(gbs)
    bs[::2] = bs[::2, ::-1]  # mix windings
    expect = [rectangle_iou(a, b) for b in bs]
    np.testing.assert_allclose(rectangle_iou_many(a, bs), expect, atol=1e-9)


def test_iou_agrees_with_opencv():
    rng = np.random.default_rng(0)
    for _ in range(200):
        ga = Grasp(*rng.uniform(20, 60, 2), rng.uniform(-2, 2), *rng.uniform(3, 40, 2))
        gb = Grasp(*rng.uniform(20, 60, 2), rng.uniform(-2, 2), *rng.uniform(3, 40, 2))
        a, b = ga.to_rectangle(), gb.to_rectangle()
        _, pts = cv2.rotatedRectangleIntersection(cv2.minAreaRect(a.astype(np.float32)),
                                                  cv2.minAreaRect(b.astype(np.float32)))
        inter = 0.0 if pts is None else cv2.contourArea(cv2.convexHull(pts.astype(np.float32)))
        ref = inter / (ga.width * ga.length + gb.width * gb.length - inter)
        assert rectangle_iou(a, b) == pytest.approx(ref, abs=1e-3)


# --------------------------------------------------------------------------------------------- metric


def test_metric_angle_threshold_is_inclusive():
    truth = Grasp(50, 50, 0.0, 40, 20)
    at_30 = Grasp(50, 50, math.radians(30), 40, 20)
    past_30 = Grasp(50, 50, math.radians(30.5), 40, 20)
    assert grasp_correct(at_30, [truth])
    assert grasp_correct(Grasp(50, 50, math.radians(-30), 40, 20), [truth])
    assert not grasp_correct(past_30, [truth])
    assert grasp_correct(past_30, [truth], angle_threshold=math.radians(31))


def test_metric_across_the_wrap():
    truth = Grasp(50, 50, math.radians(-89), 40, 20).to_rectangle()[None]
    assert grasp_correct(Grasp(50, 50, math.radians(89), 40, 20), truth)
    assert grasp_correct(Grasp(50, 50, math.radians(65), 40, 20), truth)  # 26 degrees apart
    assert not grasp_correct(Grasp(50, 50, math.radians(55), 40, 20), truth)  # 36 degrees apart
    # The 180-degree twin (corners rotated by two) is the same grasp.
    assert grasp_correct(truth[0][[2, 3, 0, 1]], truth)


def test_metric_iou_threshold_is_strict():
    truth = box(0, 0, 4, 1)[None]
    pred = box(0, 0, 1, 1)  # inside the truth: IoU exactly 1/4
    assert rectangle_iou(pred, truth[0]) == 0.25
    assert not grasp_correct(pred, truth)
    assert grasp_correct(pred, truth, iou_threshold=0.2499)


def test_metric_any_truth_and_empty():
    pred = Grasp(50, 50, 0.0, 40, 20)
    far = Grasp(200, 200, 0.0, 40, 20)
    turned = Grasp(50, 50, math.radians(60), 40, 20)  # overlaps, wrong angle
    assert not grasp_correct(pred, [far, turned])
    assert grasp_correct(pred, [far, turned, Grasp(55, 52, 0.2, 30, 20)])
    assert grasp_correct(pred.to_rectangle(), grasps_to_rectangles([far, pred]))
    assert not grasp_correct(pred, [])
    assert not grasp_correct(pred, np.zeros((0, 4, 2)))


# -------------------------------------------------------------------------------------- angle classes


def test_angle_class_round_trip_and_constants():
    assert NUM_ANGLE_CLASSES == 19 and BACKGROUND_CLASS == 0
    classes = np.arange(1, 19)
    angles = class_to_angle(classes)
    np.testing.assert_allclose(np.degrees(angles), -90 + 10 * (classes - 1))
    np.testing.assert_array_equal(angle_to_class(angles), classes)
    assert angle_to_class(angles).dtype == np.int32
    assert angle_to_class(0.0) == 10 and isinstance(angle_to_class(0.0), int)
    assert class_to_angle(10) == 0.0 and isinstance(class_to_angle(10), float)
    np.testing.assert_array_equal(angle_to_class(angles + np.pi), classes)
    np.testing.assert_array_equal(angle_to_class(angles.reshape(3, 6) - 4 * np.pi), classes.reshape(3, 6))


@pytest.mark.parametrize(
    "deg, cls",
    [(-95, 1), (-90, 1), (-85.001, 1), (-85, 2), (-75.001, 2), (-5, 10), (4.999, 10), (5, 11),
     (84.999, 18), (85, 1), (89.99, 1), (90, 1), (175, 10), (-176, 10)],
)
def test_angle_class_bin_edges(deg, cls):
    assert angle_to_class(math.radians(deg)) == cls


def test_crop_format_classes():
    cls = np.arange(1, 20)
    theta = np.radians((cls - 1) * 10 - 90)
    expect = np.where(cls == 19, 1, cls)
    np.testing.assert_array_equal(angle_to_class(theta), expect)


def test_class_to_angle_rejects_background_and_bad_values():
    for bad in (0, 19, -1, np.array([3, 0]), 2.5):
        with pytest.raises(ValueError, match="class"):
            class_to_angle(bad)
    with pytest.raises(ValueError, match="finite"):
        angle_to_class(np.array([0.0, np.nan]))


# ---------------------------------------------------------------------------------------- target maps


def test_render_maps_values():
    theta = math.radians(25)
    g = Grasp(40, 36, theta, 45, 21)
    maps = render_grasp_maps(g.to_rectangle()[None], (72, 80))
    assert set(maps) == {"quality", "cos", "sin", "width", "angle_class"}
    for k in ("quality", "cos", "sin", "width"):
        assert maps[k].shape == (72, 80) and maps[k].dtype == np.float32
    assert maps["angle_class"].dtype == np.int32
    inside = maps["quality"] == 1
    # The centre third of the opening, the whole jaw: about a third of the rectangle's area.
    assert inside.sum() == pytest.approx(45 * 21 / 3, rel=0.15)
    assert np.unique(maps["quality"]).tolist() == [0.0, 1.0]
    r, c = 36, 40
    assert maps["quality"][r, c] == 1
    assert maps["cos"][r, c] == pytest.approx(math.cos(2 * theta), abs=1e-6)
    assert maps["sin"][r, c] == pytest.approx(math.sin(2 * theta), abs=1e-6)
    assert maps["width"][r, c] == pytest.approx(45 / WIDTH_SCALE, abs=1e-6)
    assert maps["angle_class"][r, c] == angle_to_class(theta) == 13
    np.testing.assert_array_equal(maps["angle_class"] > 0, inside)
    # Background as GG-CNN: cos(2 * 0) = 1, everything else 0.
    out = ~inside
    assert np.all(maps["cos"][out] == 1) and np.all(maps["sin"][out] == 0) and np.all(maps["width"][out] == 0)
    # The filled region is the shrunk rectangle: every filled pixel centre within it (+ half a pixel).
    rows, cols = np.nonzero(inside)
    d = np.array([math.cos(theta), -math.sin(theta)])
    n = np.array([math.sin(theta), math.cos(theta)])
    rel = np.stack([cols - 40, rows - 36], axis=1)
    assert np.abs(rel @ d).max() <= 45 / 6 + 0.75
    assert np.abs(rel @ n).max() <= 21 / 2 + 0.75
    assert np.abs(rel @ d).max() >= 45 / 6 - 1


def test_render_maps_width_scale_and_clip():
    g = Grasp(30, 30, 0.0, 90, 10)
    assert render_grasp_maps(g.to_rectangle()[None], (64, 64))["width"][30, 30] == pytest.approx(0.6)
    assert render_grasp_maps(g.to_rectangle()[None], (64, 64), width_scale=60.0)["width"][30, 30] == 1.0


def test_render_maps_overwrite_clip_and_empty():
    first = Grasp(30, 30, 0.0, 30, 20).to_rectangle()
    second = Grasp(30, 30, math.radians(90 - 1e-6), 30, 20).to_rectangle()
    maps = render_grasp_maps(np.stack([first, second]), (64, 64))
    assert maps["cos"][30, 30] == pytest.approx(-1, abs=1e-5)  # the later one wins
    # Only the first covers row 22 (its jaw runs along y), only the second column 22.
    assert maps["cos"][22, 30] == 1 and maps["quality"][22, 30] == 1 and maps["angle_class"][22, 30] == 10
    assert maps["cos"][30, 22] == pytest.approx(-1, abs=1e-5) and maps["angle_class"][30, 22] == 1
    assert maps["quality"][22, 22] == 0

    # Partly outside: the visible part is drawn; wholly outside: nothing.
    edge = Grasp(0, 30, 0.0, 30, 20).to_rectangle()
    gone = Grasp(-50, -50, 0.3, 30, 20).to_rectangle()
    maps = render_grasp_maps(np.stack([edge, gone]), (64, 64))
    assert maps["quality"][30, 0] == 1 and maps["quality"][30, 6] == 0
    assert 0.4 < maps["quality"].sum() / (30 * 20 / 3) < 0.7
    assert render_grasp_maps(gone[None], (64, 64))["quality"].sum() == 0

    empty = render_grasp_maps(np.zeros((0, 4, 2)), (16, 24))
    assert empty["quality"].shape == (16, 24) and empty["quality"].sum() == 0 and np.all(empty["cos"] == 1)
    with pytest.raises(ValueError, match="non-finite"):
        render_grasp_maps(np.full((1, 4, 2), np.nan), (16, 16))


def test_class_to_angle_takes_whole_floats_and_names_the_bad_classes():
    """Classes read from a float array (a label file, a network's argmax cast to float) are whole numbers:
    accepted, odd or even; the error lists up to five bad values, sorted."""
    assert class_to_angle(3.0) == pytest.approx(math.radians(-70)) and isinstance(class_to_angle(3.0), float)
    np.testing.assert_allclose(np.degrees(class_to_angle(np.array([1.0, 10.0, 18.0]))), [-90, 0, 80])
    with pytest.raises(ValueError, match=r"^class_to_angle: classes must be integers 1\.\.18, got 2\.5$"):
        class_to_angle(2.5)
    with pytest.raises(ValueError, match=r"^class_to_angle: classes must be in 1\.\.18 \(class 0 is background "
                                         r"and has no angle\), got \[-1  0 19 20 21\]$"):
        class_to_angle(np.array([0, 5, 19, -1, 20, 21, 22, 23]))


def test_rectangles_to_grasps_names_its_argument():
    with pytest.raises(ValueError, match=r"^rects: expected an \(N, 4, 2\) array of rectangles or Grasps, got shape"):
        rectangles_to_grasps(np.zeros((2, 3, 2)))


# ------------------------------------------------------------------- the survivors of a mutation run


def test_every_entry_point_names_its_bad_argument():
    bad = np.zeros((3, 2))
    cases = {"corners": lambda: Grasp.from_rectangle(bad), "rects": lambda: rectangle_angles(np.zeros((2, 3, 2))),
             "a": lambda: rectangle_iou_many(bad, [square()]), "bs": lambda: rectangle_iou_many(square(), bad[None]),
             "pred": lambda: grasp_correct(bad, [square()]), "truths": lambda: grasp_correct(square(), bad[None]),
             "rectangles": lambda: render_grasp_maps(bad[None], (8, 8))}
    for name, call in cases.items():
        with pytest.raises(ValueError, match=rf"^{name}: expected an? \(N?,? ?4, 2\) array"):
            call()
    with pytest.raises(ValueError, match=r"^render_grasp_maps: rectangles contain non-finite corners$"):
        render_grasp_maps(np.full((1, 4, 2), np.inf), (8, 8))
    with pytest.raises(ValueError, match=r"^angle_to_class: angles must be finite, got \[ nan  inf -inf\]$"):
        angle_to_class([0.0, np.nan, 1.0, np.inf, -np.inf, np.nan])


def test_rectangles_in_any_container_and_precision():
    """Nested lists, an empty list and float32 corners are the same rectangles as float64 arrays."""
    g = Grasp(12.5, 7.25, 0.3, 10.0, 4.0)
    rect = g.to_rectangle()
    assert rectangles_to_grasps([rect.tolist()]) == [Grasp.from_rectangle(rect)]
    assert rectangles_to_grasps([]) == [] and rectangle_angles([]).shape == (0,)
    np.testing.assert_array_equal(rectangle_angles(rect.astype(np.float32)),
                                  rectangle_angles(rect.astype(np.float32).astype(np.float64)))
    assert rectangle_angles(rect)[0] == pytest.approx(0.3, abs=1e-12)  # the p0->p1 angle is the grasp's
    assert rectangle_angles(Grasp(0, 0, -1.2, 10, 4).to_rectangle())[0] == pytest.approx(-1.2, abs=1e-12)
    t = np.float32(-3.0543263)  # -175.000006 degrees: class 10; float32 arithmetic would round it to -175 (11)
    assert angle_to_class(t) == angle_to_class(float(t)) == 10


def test_iou_many_triangles_small_rectangles_and_a_clockwise_container():
    a = box(0, 0, 10, 10)
    c, r = 12.0, 4 * math.sqrt(2)
    diamond = np.array([[c - r, c], [c, c - r], [c + r, c], [c, c + r]])  # its intersection with a: a triangle
    assert rectangle_iou_many(a, diamond[None])[0] == pytest.approx(rectangle_iou(a, diamond), rel=1e-12)
    assert rectangle_iou_many(a, diamond[None])[0] > 0.008
    tiny, half = box(0, 0, 0.5, 0.5), box(0.25, 0, 0.75, 0.5)  # areas 0.25: an IoU of 1/3
    assert rectangle_iou_many(tiny, half[None])[0] == pytest.approx(1 / 3, rel=1e-12)
    assert rectangle_iou_many(half, tiny[None])[0] == pytest.approx(1 / 3, rel=1e-12)
    inner = box(2, 3, 5, 7)
    assert rectangle_iou_many(a[::-1], inner[None])[0] == pytest.approx(12 / 100, rel=1e-12)  # a clockwise
    # far from the origin, 1e-5 px apart: no overlap at all
    far = box(1000, 0, 1010, 10)
    assert rectangle_iou_many(far, box(1010 + 1e-5, 0, 1020, 10)[None])[0] == 0.0


def test_metric_compares_angle_differences_not_sums():
    truth = Grasp(50, 50, 0.4, 40, 20)
    assert grasp_correct(Grasp(50, 50, 0.4, 40, 20), [truth])
    assert grasp_correct(Grasp(50, 50, 0.4 + math.radians(29), 40, 20), [truth])
    assert not grasp_correct(Grasp(50, 50, -0.4, 40, 20), [truth])  # 46 degrees apart
    assert grasp_correct(Grasp(50, 50, 0.4, 40, 20).to_rectangle(), [truth.to_rectangle()])


def test_render_maps_shrink_edges_and_empty_dtype():
    """The filled band is a third of the opening (10 px of 30: columns 25..35 with both edges); a rectangle
    reaching into the image from any side is drawn, in a tall and a wide image."""
    m = render_grasp_maps(Grasp(30, 30, 0.0, 30, 21).to_rectangle()[None], (64, 64))
    rows, cols = np.nonzero(m["quality"] == 1)
    assert (cols.min(), cols.max()) == (25, 35) and 19 <= rows.min() <= rows.max() <= 42
    for shape in ((100, 40), (40, 100)):
        h, w = shape
        for x, y in ((-2.0, h / 2), (w + 1.0, h / 2), (w / 2, -4.0), (w / 2, h + 3.0), (w - 1.0, h - 2.0),
                     (0.5, 0.5)):
            drawn = render_grasp_maps(Grasp(x, y, 0.6, 24, 12).to_rectangle()[None], shape)["quality"]
            assert drawn.sum() > 0, (shape, x, y)
    # shrunk rectangles ending 0.2 px past a first or a last pixel centre: that row or column is drawn
    for g, (rows, cols) in ((Grasp(-4.8, 20, 0.0, 30, 10), (slice(None), 0)), (Grasp(67.8, 20, 0.0, 30, 10),
                             (slice(None), 63)), (Grasp(20, -4.8, 0.0, 30, 10), (0, slice(None))),
                            (Grasp(20, 67.8, 0.0, 30, 10), (63, slice(None)))):
        assert render_grasp_maps(g.to_rectangle()[None], (64, 64))["quality"][rows, cols].sum() > 0, g
    # corner 0 (right of the image, below its width) outside, the rest inside
    assert render_grasp_maps(Grasp(38, 80, -1.5, 24, 12).to_rectangle()[None], (100, 40))["quality"].sum() > 0
    empty = render_grasp_maps([], (8, 8))
    assert empty["angle_class"].dtype == np.int32 and empty["quality"].sum() == 0


def test_wrap_angle_and_corners_in_float64_and_the_rounding_guard():
    from jaxgrasp.grasp import corners, plane, wrap_angle

    below = np.nextafter(-math.pi / 2, -math.inf)  # one ulp below -pi/2: np.mod rounds its shift up to pi
    assert -math.pi / 2 <= wrap_angle(below) < math.pi / 2
    four = np.float32(4.0)
    assert wrap_angle(four) == wrap_angle(float(four)) == 4.0 - math.pi
    values = (np.float32(12.3), np.float32(45.6), np.float32(0.7), np.float32(30.1), np.float32(9.9))
    np.testing.assert_array_equal(corners(*values), corners(*(float(v) for v in values)))
    rect32 = Grasp(12.3, 45.6, 0.7, 30.1, 9.9).to_rectangle().astype(np.float32)
    assert Grasp.from_rectangle(rect32) == Grasp.from_rectangle(rect32.astype(np.float64))
    other = Grasp(15.0, 44.0, 0.2, 25.0, 12.0).to_rectangle()
    assert rectangle_iou(rect32, other) == rectangle_iou(rect32.astype(np.float64), other)
    assert angle_to_class(math.radians(85) - 1e-12) == 1  # just below 85 degrees: the upper bin, class 1
    m = np.zeros((2, 3, 1))
    assert plane(m, 2).shape == (2, 3) and plane(m[..., 0], 2).shape == (2, 3)
    assert plane(np.zeros((4, 2, 3, 1)), 3).shape == (4, 2, 3) and plane(np.zeros((2, 3, 19)), 2).shape == (2, 3, 19)
    assert plane(np.zeros((2, 3, 1)), 3).shape == (2, 3, 1)  # a batch of one-column images stays


def test_rectangle_iou_names_its_arguments_and_small_rectangles():
    for name, args in (("a", (np.zeros((3, 2)), square())), ("b", (square(), np.zeros((3, 2))))):
        with pytest.raises(ValueError, match=rf"^{name}: expected a \(4, 2\) array"):
            rectangle_iou(*args)
    tiny, half = box(0, 0, 0.5, 0.5), box(0.25, 0, 0.75, 0.5)  # areas 0.25: an IoU of 1/3
    assert rectangle_iou(tiny, half) == pytest.approx(1 / 3, rel=1e-12)
    assert rectangle_iou(half, tiny) == pytest.approx(1 / 3, rel=1e-12)
