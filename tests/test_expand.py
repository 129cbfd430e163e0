"""jaxgrasp.data.expand and `python -m train.expand`: labels land on their pixels, drops are counted, output is
Cornell format and deterministic."""

import json
import math
import os

import cv2
import numpy as np
import pytest

from jaxgrasp.data import CornellReader, write_cornell_sample
from jaxgrasp.data.expand import MANIFEST_FILE, ExpandConfig, expand_sample, expansion_matrix
from jaxgrasp.data.sample import GraspSample
from jaxgrasp.data.transforms import warp_points
from jaxgrasp.grasp import Grasp, rectangle_iou

FRAME = (480, 640)
MARK = 200


def polygon_mask(rect, shape):
    mask = np.zeros(shape, np.uint8)
    cv2.fillPoly(mask, [np.round(np.asarray(rect) * 256).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=8)
    return mask.astype(bool)


def drawn_sample(grasps, *, rgb=True, depth=True):
    """A frame with rectangle k filled in RGB channel k (value MARK) and all of them 0.2 m up in depth."""
    rects = np.stack([g.to_rectangle() for g in grasps])
    image = np.zeros(FRAME + (3,), np.uint8)
    d = np.full(FRAME, 0.7, np.float32)
    for k, r in enumerate(rects):
        m = polygon_mask(r, FRAME)
        image[m, k] = MARK
        d[m] = 0.5
    return GraspSample(name="drawn", rectangles=rects, rgb=image if rgb else None, depth=d if depth else None,
                       object_ids=np.arange(len(rects), dtype=np.int64) + 7)


def drawn_region(image, k):
    """Pixels of rectangle k after resampling: at least half the mark (the interpolated edge's midpoint)."""
    return image[..., k] >= MARK / 2


def iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_a_drawn_rectangle_lands_on_its_transformed_rectangle():
    grasps = [Grasp(290, 220, 0.4, 110, 40), Grasp(360, 270, -1.0, 90, 40)]
    sample = drawn_sample(grasps)
    out = expand_sample(sample, np.random.default_rng(0), ExpandConfig(factor=6, max_shift=20))
    assert len(out) == 6 and len({round(o.rotation_deg, 6) for o in out}) == 6
    for o in out:
        assert o.rgb.shape == (320, 320, 3) and o.depth.shape == (320, 320) and o.depth.dtype == np.float32
        assert len(o.rectangles) == 2 and o.object_ids.tolist() == [7, 8]
        for k, rect in enumerate(o.rectangles):
            label = polygon_mask(rect, (320, 320))
            assert iou(drawn_region(o.rgb, k), label) > 0.9
        labels = polygon_mask(o.rectangles[0], (320, 320)) | polygon_mask(o.rectangles[1], (320, 320))
        assert iou(o.depth < 0.6, labels) > 0.9
        # angle: the rotation adds to the grasp angle (up to the recipe's slight x/y anisotropy)
        before = np.array([Grasp.from_rectangle(r).angle for r in sample.rectangles])
        after = np.array([Grasp.from_rectangle(r).angle for r in o.rectangles])
        diff = np.mod(after - before - math.radians(o.rotation_deg) + math.pi / 2, math.pi) - math.pi / 2
        assert np.all(np.abs(diff) < math.radians(3))


def test_matrix_composes_the_recipe_exactly():
    config = ExpandConfig()
    matrix, box, to_crop = expansion_matrix(FRAME, config, 0.0, (0.0, 0.0))
    # pad 80 + resize back = x' = (x + 80.5) * 0.8 - 0.5, y' = (y + 80.5) * 0.75 - 0.5; crop at (144, 64)
    assert np.allclose(warp_points([10.0, 20.0], to_crop), [(10 + 80.5) * 0.8 - 0.5 - 144,
                                                            (20 + 80.5) * 0.75 - 0.5 - 64])
    # the crop (351) + replicate pad (75) then resize 501 -> 320: the crop's centre is the output's
    assert np.allclose(warp_points(warp_points([175.0, 175.0], np.linalg.inv(to_crop)), matrix), [159.5, 159.5])
    assert np.allclose(warp_points([[box[0], box[1]], [box[2], box[3]]], to_crop), [[0, 0], [350, 350]])
    # rotation about the output centre and a shift of 501/320 scaled pixels
    shifted, _, _ = expansion_matrix(FRAME, config, 90.0, (10.0, -5.0))
    centre = warp_points([175.0, 175.0], np.linalg.inv(to_crop))
    assert np.allclose(warp_points(centre, shifted), [159.5 + 10 * 320 / 501, 159.5 - 5 * 320 / 501])


def test_rectangles_leaving_the_frame_or_the_crop_are_dropped_and_counted():
    # one in the middle, one near the left edge of the frame: outside the 351 crop whatever the draw
    sample = drawn_sample([Grasp(320, 240, 0.0, 40, 16), Grasp(40, 240, 0.0, 40, 16)])
    out = expand_sample(sample, np.random.default_rng(1), ExpandConfig(factor=3))
    assert all(o.dropped == 1 and len(o.rectangles) == 1 and o.object_ids.tolist() == [7] for o in out)
    # a corner beyond the output frame: without the replicate padding the 351 crop fills more than the
    # 320 output, and a shift pushes a rectangle near the crop's edge out of the frame but not out of the crop
    config = ExpandConfig(factor=1, replicate_pad=0, max_rotation_deg=0.0, max_shift=50.0)
    edge = drawn_sample([Grasp(320, 240, 0.0, 40, 16), Grasp(500, 240, 0.0, 40, 16)])
    _, _, to_crop = expansion_matrix(FRAME, config, 0.0, (0.0, 0.0))
    assert warp_points(edge.rectangles[1], to_crop).max() < 350
    drops = [expand_sample(edge, np.random.default_rng(s), config)[0] for s in range(12)]
    for o in drops:
        matrix, _, _ = expansion_matrix(FRAME, config, o.rotation_deg, o.shift)
        out_of_frame = warp_points(edge.rectangles[1], matrix)[:, 0].max() > 319.5
        assert o.dropped == int(out_of_frame) and len(o.rectangles) == 2 - o.dropped
    assert 0 < sum(o.dropped for o in drops) < 12


def test_expansion_is_deterministic_per_seed():
    sample = drawn_sample([Grasp(320, 240, 0.3, 50, 20)])
    a = expand_sample(sample, np.random.default_rng([5, 0]), ExpandConfig(factor=2))
    b = expand_sample(sample, np.random.default_rng([5, 0]), ExpandConfig(factor=2))
    c = expand_sample(sample, np.random.default_rng([6, 0]), ExpandConfig(factor=2))
    assert all(np.array_equal(x.rgb, y.rgb) and np.array_equal(x.rectangles, y.rectangles) for x, y in zip(a, b))
    assert not np.array_equal(a[0].rectangles, c[0].rectangles)


def test_a_small_frame_is_an_error_naming_the_sample():
    small = GraspSample(name="tiny", rectangles=np.zeros((0, 4, 2)), rgb=np.zeros((200, 300, 3), np.uint8))
    with pytest.raises(ValueError, match="tiny.*351"):
        expand_sample(small, np.random.default_rng(0), ExpandConfig())


def test_command_writes_cornell_samples_that_read_back(tmp_path, capsys):
    from train.expand import main

    src = tmp_path / "in"
    for i, grasps in enumerate([[Grasp(300, 230, 0.4, 100, 40)], [Grasp(330, 250, -0.7, 90, 40),
                                                                  Grasp(20, 20, 0.0, 30, 10)]]):
        s = drawn_sample(grasps)
        write_cornell_sample(src / "01", 100 + i, rgb=s.rgb, depth=s.depth, rectangles=s.rectangles)
    # a third sample with RGB only: expanded with what it has
    s = drawn_sample([Grasp(310, 240, 1.2, 100, 40)], depth=False)
    write_cornell_sample(src / "01", 102, rgb=s.rgb, depth=None, rectangles=s.rectangles)
    out = tmp_path / "out"
    counts = main(["--dataset-path", str(src), "--out", str(out), "--factor", "2", "--seed", "1", "--no-progress"])
    printed = capsys.readouterr().out
    assert counts["written"] == 6 and counts["rectangles_dropped"] == 2 and counts["failed_inputs"] == 0
    assert str(out) in printed and "wrote 6 samples" in printed and "dropped 2 rectangles" in printed
    reader = CornellReader(out, use_depth=False)
    assert len(reader) == 6
    manifest = json.loads((out / MANIFEST_FILE).read_text())
    assert [m["source"] for m in manifest["samples"]] == ["01/pcd0100"] * 2 + ["01/pcd0101"] * 2 + ["01/pcd0102"] * 2
    for i, entry in enumerate(manifest["samples"]):
        sample = reader[i]
        assert sample.rgb.shape == (320, 320, 3) and len(sample.rectangles) == entry["rectangles"] == 1
        has_depth = os.path.exists(str(out / f"pcd{i:04d}d.tiff"))
        assert has_depth == (entry["source"] != "01/pcd0102")
        assert iou(drawn_region(sample.rgb, 0), polygon_mask(sample.rectangles[0], (320, 320))) > 0.9
    again = main(["--dataset-path", str(src), "--out", str(tmp_path / "again"), "--factor", "2", "--seed", "1",
                  "--no-progress"])
    assert again["written"] == 6
    assert (tmp_path / "again" / "pcd0003cpos.txt").read_text() == (out / "pcd0003cpos.txt").read_text()


def test_command_without_a_dataset_path_expands_a_synthetic_demo_set(tmp_path, monkeypatch, capsys):
    import train.expand

    monkeypatch.setattr(train.expand, "DEMO_COUNT", 2)
    counts = train.expand.main(["--out", str(tmp_path / "demo"), "--factor", "1", "--no-progress"])
    assert counts["inputs"] == 2 and counts["written"] >= 1
    assert "synthetic" in capsys.readouterr().out
    assert len(CornellReader(tmp_path / "demo")) == counts["written"]


def test_command_names_a_missing_input_folder(tmp_path):
    from train.expand import main

    with pytest.raises(SystemExit, match="nowhere"):
        main(["--dataset-path", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])


def test_rectangle_iou_of_label_and_drawn_region_after_expansion():
    """The same check through the exact IoU of rectangles: the drawn region's min-area box vs the label."""
    sample = drawn_sample([Grasp(320, 240, 0.9, 80, 30)])
    o = expand_sample(sample, np.random.default_rng(3), ExpandConfig(factor=1))[0]
    ys, xs = np.nonzero(drawn_region(o.rgb, 0))
    box = cv2.boxPoints(cv2.minAreaRect(np.stack([xs, ys], 1).astype(np.float32)))
    assert rectangle_iou(box, o.rectangles[0]) > 0.9


def test_real_cornell_images_expand_and_read_back(real_data, tmp_path):
    from jaxgrasp.data.expand import expand_dataset

    counts = expand_dataset("cornell", real_data / "cornell", tmp_path, ExpandConfig(factor=2), progress=False)
    assert counts["inputs"] == 2 and counts["written"] == 4 and counts["failed_inputs"] == 0
    reader = CornellReader(tmp_path)
    sample = reader[0]
    assert sample.rgb.shape == (320, 320, 3) and sample.depth.shape == (320, 320)
    assert counts["rectangles_kept"] + counts["rectangles_dropped"] == 2 * 2 * 3
