"""Synthetic data: scenes look like a table top, labels follow the geometry, output is deterministic and
round-trips through the Cornell reader."""

import json
import math

import cv2
import numpy as np
import pytest

from jaxgrasp.data import CornellReader
from jaxgrasp.data import synthetic as syn
from jaxgrasp.data.sample import GraspSample
from jaxgrasp.grasp import WIDTH_SCALE, rectangles_to_grasps, render_grasp_maps

SHAPE = (480, 640)


@pytest.fixture(scope="module")
def scenes():
    """A handful of scenes of both modes, rendered once for the module."""
    single = [syn.generate_sample(11, i) for i in range(6)]
    multi = [syn.generate_sample(11, i, multi=True) for i in range(3)]
    return single, multi


def _to_sample(scene, name):
    """The scene as a GraspSample (what CornellReader returns for it, object ids kept in single mode too)."""
    return GraspSample(name=name, rectangles=scene.rectangles, rgb=scene.rgb, depth=scene.depth,
                       object_ids=scene.object_ids, negatives=scene.negatives)


def _centres(scene):
    c = np.rint(scene.rectangles.mean(axis=1)).astype(int)
    return c[:, 0], c[:, 1]


def test_scene_arrays_are_cornell_like(scenes):
    single, multi = scenes
    for scene in single + multi:
        assert scene.rgb.shape == SHAPE + (3,) and scene.rgb.dtype == np.uint8
        assert scene.depth.shape == SHAPE and scene.depth.dtype == np.float32
        assert np.isfinite(scene.depth).all()
        # Table 0.6-0.7 m with a few degrees of tilt; objects rise at most ~12 cm above it.
        assert 0.56 <= float(np.median(scene.depth)) <= 0.74
        assert 0.45 < scene.depth.min() and scene.depth.max() < 0.76
        assert scene.rectangles.ndim == 3 and scene.rectangles.shape[1:] == (4, 2) and len(scene.rectangles)
        assert scene.negatives.shape[1:] == (4, 2) and len(scene.negatives)
        assert scene.object_ids.shape == (len(scene.rectangles),) and scene.object_ids.dtype == np.int64
        grasps = rectangles_to_grasps(scene.rectangles)
        cfg = syn.SceneConfig()
        assert all(abs(g.length - cfg.jaw_px) < 1e-6 for g in grasps)
        assert all(cfg.min_chord_px + cfg.margin_px <= g.width <= cfg.max_opening_px + cfg.margin_px + 1e-6
                   for g in grasps)
    for scene in single:
        assert len(scene.families) == 1 and set(scene.object_ids) == {0}
    sample = _to_sample(multi[0], "x")
    assert sample.name == "x" and sample.rectangles is multi[0].rectangles and sample.shape == SHAPE


def test_every_rectangle_lies_on_its_object(scenes):
    single, multi = scenes
    for scene in single + multi:
        x, y = _centres(scene)
        assert (scene.labels[y, x] == scene.object_ids + 1).all()
        # Depth under each centre (3x3 median against the noise) is well above the table.
        depth = cv2.medianBlur(scene.depth, 3)
        assert (depth[y, x] < scene.table_depth[y, x] - 0.005).all()


def test_quality_map_lies_on_objects(scenes):
    single, multi = scenes
    for scene in single + multi:
        maps = render_grasp_maps(scene.rectangles, SHAPE)
        positive = maps["quality"] > 0
        assert positive.sum() > 50
        assert (scene.labels[positive] > 0).mean() > 0.85
        assert maps["width"][positive].max() <= 1.0
        assert maps["width"][positive].min() >= (syn.SceneConfig().min_chord_px + 16) / WIDTH_SCALE - 1e-6


def test_objects_stay_in_the_central_crop(scenes):
    single, multi = scenes
    h, w = SHAPE
    for scene in single:
        ys, xs = np.nonzero(scene.labels)
        assert abs(xs.mean() - (w - 1) / 2) <= 110 and abs(ys.mean() - (h - 1) / 2) <= 110
    for scene in single + multi:
        ys, xs = np.nonzero(scene.labels)
        inside = (abs(xs - w / 2) <= 150) & (abs(ys - h / 2) <= 150)
        assert inside.mean() > 0.9


def test_same_seed_same_scene_and_other_seeds_differ():
    a = syn.generate_sample(5, 3)
    b = syn.render_scene(np.random.default_rng([5, 3]))
    for field in ("rgb", "depth", "rectangles", "negatives", "object_ids", "labels", "table_depth"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert a.families == b.families
    for other in (syn.generate_sample(6, 3), syn.generate_sample(5, 4)):
        assert not np.array_equal(a.depth, other.depth)
        assert not np.array_equal(a.rgb, other.rgb)
    with pytest.raises(ValueError, match="non-negative"):
        syn.sample_rng(-1, 0)


def test_multi_objects_are_apart_and_all_labelled(scenes):
    _, multi = scenes
    cfg = syn.SceneConfig()
    lo, hi = cfg.multi_objects
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.min_gap_px - 1,) * 2)
    for scene in multi:
        n = len(scene.families)
        assert lo <= n <= hi
        assert set(np.unique(scene.labels)) == set(range(n + 1))
        assert set(scene.object_ids.tolist()) == set(range(n))
        for k in range(n):
            grown = cv2.dilate((scene.labels == k + 1).astype(np.uint8), kernel).astype(bool)
            others = (scene.labels > 0) & (scene.labels != k + 1)
            assert not (grown & others).any(), f"object {k} is closer than {cfg.min_gap_px} px to another"


def test_all_families_appear_over_seeds():
    seen = set()
    for i in range(12):
        seen.update(syn.generate_sample(2, i, multi=True).families)
    assert seen == set(syn.FAMILIES)


@pytest.mark.parametrize("family", syn.FAMILIES)
def test_each_family_renders_graspable_objects(family):
    cfg = syn.SceneConfig(families=(family,))
    scene = syn.generate_sample(0, 0, config=cfg)
    assert scene.families == (family,)
    x, y = _centres(scene)
    assert (scene.labels[y, x] == 1).all()
    height = scene.table_depth - scene.depth
    top = height[scene.labels == 1]
    assert np.median(top) > 0.008
    if family in ("cylinder_lying", "ellipsoid"):  # curved tops: the height varies across the object
        assert np.percentile(top, 90) - np.percentile(top, 10) > 0.003
    # Outline concavity: deepest convexity defect of the footprint, in pixels (about 1 for pixelated convex
    # outlines).
    contour = cv2.findContours((scene.labels == 1).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0][0]
    defects = cv2.convexityDefects(contour, cv2.convexHull(contour, returnPoints=False))
    depth = 0.0 if defects is None else np.asarray(defects).reshape(-1, 4)[:, 3].max() / 256
    if family in ("nonconvex_polygon", "l_shape", "t_shape"):
        assert depth > 2.5
    else:
        assert depth < 1.5


def test_label_grasps_box_and_disc_geometry():
    """A 30x80 px box at 20 degrees: grasps across it (width 30 + margin) and end to end (80 < max opening);
    a disc of diameter 41: grasps through its centre at any angle, width 41 + margin."""
    cfg = syn.SceneConfig()
    labels = np.zeros(SHAPE, np.int16)
    corners = cv2.boxPoints(((320.0, 240.0), (80.0, 30.0), -20.0))  # long axis 20 deg anti-clockwise on screen
    cv2.fillPoly(labels, [np.round(corners).astype(np.int32)], 1)
    cv2.circle(labels, (180, 240), 20, 2, -1)
    positives, negatives, ids = syn.label_grasps(labels)
    grasps = rectangles_to_grasps(positives)
    box = [g for g, i in zip(grasps, ids) if i == 0]
    disc = [g for g, i in zip(grasps, ids) if i == 1]
    assert len(box) >= 5 and len(disc) >= 3

    def angle_gap(a, b):
        return abs((a - b + math.pi / 2) % math.pi - math.pi / 2)

    across = [g for g in box if angle_gap(g.angle, math.radians(-70)) < math.radians(4)]
    along = [g for g in box if angle_gap(g.angle, math.radians(20)) < math.radians(4)]
    assert len(across) + len(along) == len(box) and len(across) >= 4 and along
    assert all(abs(g.width - (30 + cfg.margin_px)) <= 3 for g in across)
    assert all(abs(g.width - (80 + cfg.margin_px)) <= 3 for g in along)
    assert len({round(math.degrees(g.angle)) // 20 for g in disc}) >= 3  # several directions
    assert all(math.hypot(g.x - 180, g.y - 240) <= 4 and abs(g.width - (41 + cfg.margin_px)) <= 3 for g in disc)
    # Negatives: none of them is one of the positives.
    neg = rectangles_to_grasps(negatives)
    assert neg and all(min(math.hypot(n.x - g.x, n.y - g.y) + 20 * angle_gap(n.angle, g.angle) + abs(n.width - g.width)
                           for g in grasps) > 1.0 for n in neg)


def test_too_wide_object_has_no_grasp():
    labels = np.zeros(SHAPE, np.int16)
    labels[140:340, 170:470] = 1  # 300 x 200 px slab: wider than the gripper every way
    positives, negatives, ids = syn.label_grasps(labels)
    assert positives.shape == (0, 4, 2) and ids.shape == (0,) and negatives.shape == (0, 4, 2)


def test_written_dataset_reads_back(tmp_path):
    info = syn.generate_dataset(tmp_path, 3, 4, multi=True)
    reader = CornellReader(tmp_path)
    assert reader.names == ["01/pcd0100", "01/pcd0101", "01/pcd0102"]
    for i in range(3):
        scene = syn.generate_sample(4, i, multi=True)
        sample = reader[i]
        np.testing.assert_allclose(sample.rectangles, scene.rectangles, atol=1e-9)
        np.testing.assert_allclose(sample.negatives, scene.negatives, atol=1e-9)
        np.testing.assert_array_equal(sample.object_ids, scene.object_ids)
        np.testing.assert_allclose(sample.depth, scene.depth, atol=1e-6)
        np.testing.assert_array_equal(sample.rgb, scene.rgb)
    meta = json.loads((tmp_path / syn.METADATA_FILE).read_text())
    assert meta["count"] == 3 and meta["seed"] == 4 and meta["mode"] == "multi"
    assert meta["version"] == syn.GENERATOR_VERSION and meta["config"] == syn.SceneConfig().to_dict()
    assert info["positives"] == sum(len(reader[i].rectangles) for i in range(3))
    assert syn.dataset_is_current(tmp_path, 3, 4, multi=True)
    assert not syn.dataset_is_current(tmp_path, 4, 4, multi=True)
    assert not syn.dataset_is_current(tmp_path, 3, 5, multi=True)
    assert not syn.dataset_is_current(tmp_path, 3, 4, multi=False)
    assert not syn.dataset_is_current(tmp_path, 3, 4, multi=True, config=syn.SceneConfig(jaw_px=25.0))


def test_single_mode_writes_no_object_ids_and_workers_do_not_change_files(tmp_path):
    syn.generate_dataset(tmp_path / "one", 2, 9, workers=1)
    syn.generate_dataset(tmp_path / "two", 2, 9, workers=2)
    names = sorted(p.name for p in (tmp_path / "one" / "01").iterdir())
    assert names == ["pcd0100cneg.txt", "pcd0100cpos.txt", "pcd0100d.tiff", "pcd0100r.png",
                     "pcd0101cneg.txt", "pcd0101cpos.txt", "pcd0101d.tiff", "pcd0101r.png"]
    for name in names:
        assert (tmp_path / "one" / "01" / name).read_bytes() == (tmp_path / "two" / "01" / name).read_bytes(), name


def test_sample_location_follows_cornell_numbering(tmp_path):
    assert syn.sample_location(tmp_path, 0) == (str(tmp_path / "01"), 100)
    assert syn.sample_location(tmp_path, 99) == (str(tmp_path / "01"), 199)
    assert syn.sample_location(tmp_path, 100) == (str(tmp_path / "02"), 200)
    assert syn.sample_location(tmp_path, 934) == (str(tmp_path / "10"), 1034)


def test_command_line(tmp_path, capsys):
    from train import make_synthetic

    out = tmp_path / "set"
    info = make_synthetic.main(["--out", str(out), "--count", "2", "--seed", "1", "--workers", "1", "--no-progress"])
    text = capsys.readouterr().out
    assert "wrote 2 single-object samples" in text and "MiB per sample" in text
    assert info["bytes"] > 0 and len(CornellReader(out)) == 2
    assert make_synthetic.main(["--out", str(out), "--count", "2", "--seed", "1", "--no-progress"]) is None
    assert "nothing to do" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        make_synthetic.main(["--count", "0"])
