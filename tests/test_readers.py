"""Readers on the real samples, the Cornell writer round trip, the entry points, and every DataError."""

import os
import pickle

import cv2
import numpy as np
import pytest

from jaxgrasp.data import READERS, CornellCropsReader, CornellReader, DataError, JacquardReader, open_dataset
from jaxgrasp.data.cornell import read_pcd_depth, read_rectangles, write_cornell_sample
from jaxgrasp.data.crops import read_crop_annotations
from jaxgrasp.data.jacquard import read_jacquard_grasps
from jaxgrasp.grasp import corners
from train import cornell_depth, inspect_data

JACQUARD_ID = "1a2a5a06ce083786581bb5a25b17bed6"


def edge_angle(rects):
    """Our convention, computed here independently of grasp.py: atan2(-(y1-y0), x1-x0) wrapped to [-pi/2, pi/2)."""
    d = rects[:, 1] - rects[:, 0]
    return (np.arctan2(-d[:, 1], d[:, 0]) + np.pi / 2) % np.pi - np.pi / 2


def same_angle(a, b, tol=1e-6):
    """Angles equal modulo pi (a grasp and its 180-degree twin)."""
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi / 2) % np.pi - np.pi / 2) < tol


def tiny_sample(rng, h=48, w=64):
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = (0.6 + 0.1 * rng.random((h, w))).astype(np.float32)
    return rgb, depth


# --------------------------------------------------------------------------- real files

def test_real_cornell_samples(real_data):
    reader = CornellReader(real_data / "cornell")
    assert reader.names == ["01/pcd0100", "01/pcd0101"]
    for i in range(len(reader)):
        s = reader[i]
        assert s.rectangles.shape == (3, 4, 2) and s.rectangles.dtype == np.float64
        assert s.skipped_rectangles == 0 and s.object_ids is None and s.negatives is None
        assert s.rgb.shape == (480, 640, 3) and s.rgb.dtype == np.uint8
        assert s.depth.shape == (480, 640) and s.depth.dtype == np.float32
        assert np.isfinite(s.depth).all() and (s.depth > 0).all()
        median = float(np.median(s.depth))
        assert 0.8 < median < 1.6  # metres: a Kinect about a metre from a tilted table
        for cx, cy in s.rectangles.mean(axis=1):
            centre = s.depth[int(cy), int(cx)]
            band = s.depth[int(cy) - 2: int(cy) + 3]  # same rows: the table at the same distance
            assert centre < median and centre < np.median(band) - 0.02
        assert set(s.paths) == {"rgb", "depth", "grasps"}


def test_real_cornell_rgb_is_rgb_order(real_data):
    s = CornellReader(real_data / "cornell", use_depth=False)[0]
    bgr = cv2.imread(str(real_data / "cornell" / "01" / "pcd0100r.png"))
    np.testing.assert_array_equal(s.rgb, bgr[:, :, ::-1])
    assert s.depth is None


def test_real_crops(real_data):
    root = real_data / "ivalab-crops"
    reader = pickle.loads(pickle.dumps(CornellCropsReader(root)))
    assert len(reader) == 25
    try:
        from jaxgrasp.grasp import Grasp
    except ImportError:
        Grasp = None
    for i, name in enumerate(reader.names):
        path = root / "Annotations" / (name + ".txt")
        lines = [line.split() for line in path.read_text().splitlines() if line.strip()]
        s = reader.load(i, rgb=(i < 2))
        assert len(s.rectangles) == len(lines)
        if not lines:
            continue
        cls, xmin, ymin, xmax, ymax = np.asarray(lines, dtype=float).T
        theta = np.deg2rad((cls - 1) * 10 - 90)
        assert same_angle(edge_angle(s.rectangles), theta).all()
        np.testing.assert_allclose(np.linalg.norm(s.rectangles[:, 1] - s.rectangles[:, 0], axis=1), xmax - xmin)
        np.testing.assert_allclose(np.linalg.norm(s.rectangles[:, 2] - s.rectangles[:, 1], axis=1), ymax - ymin)
        np.testing.assert_allclose(s.rectangles.mean(axis=1), np.stack([xmin + xmax, ymin + ymax], 1) / 2)
        np.testing.assert_array_equal(read_crop_annotations(reader.paths(i)["grasps"])[1], cls.astype(int))
        if Grasp is not None:
            assert same_angle([Grasp.from_rectangle(r).angle for r in s.rectangles], theta).all()
    assert reader.names[-1] == "pcd1003r_preprocessed_2" and len(reader[-1].rectangles) == 0
    assert reader[0].rgb.shape == (224, 224, 3)


def test_crops_reject_depth(real_data):
    reader = CornellCropsReader(real_data / "ivalab-crops", use_depth=True)
    with pytest.raises(DataError, match=r"pcd0100r_preprocessed_1\.png.*depth"):
        reader[0]


def test_real_jacquard_depth(real_data):
    root = real_data / "jacquard"
    with pytest.raises(DataError, match=r"0_" + JACQUARD_ID + r"_grasps\.txt: grasp file does not exist"):
        JacquardReader(root)[0]
    reader = pickle.loads(pickle.dumps(JacquardReader(root, require_grasps=False)))
    assert reader.names == [f"{JACQUARD_ID}/{k}_{JACQUARD_ID}" for k in (0, 1)]
    s = reader[0]
    assert s.rectangles.shape == (0, 4, 2)
    assert s.rgb.shape == (1024, 1024, 3) and s.depth.shape == (1024, 1024) and s.depth.dtype == np.float32
    assert 1.2 < s.depth.min() and s.depth.max() < 1.7  # perfect (rendered) depth in metres, no holes
    stereo_file = root / JACQUARD_ID / f"0_{JACQUARD_ID}_stereo_depth.tiff"
    assert (cv2.imread(str(stereo_file), cv2.IMREAD_UNCHANGED) == -1).any()  # stereo marks failures with -1
    stereo = JacquardReader(root, require_grasps=False, depth="stereo", use_rgb=False)[0]
    assert (stereo.depth > 0).all() and stereo.paths["depth"] == str(stereo_file)


def test_real_multi_object_label_files(real_data):
    counts = {}
    for path in sorted((real_data / "multi-object-labels").glob("rgb_*_annotations.txt")):
        rects, skipped = read_rectangles(path)
        lines = [line for line in path.read_text().splitlines() if line.strip()]
        assert rects.shape == (len(lines) // 4, 4, 2) and skipped == 0
        counts[path.name] = len(rects)
    assert counts == {"rgb_0000_annotations.txt": 30, "rgb_0001_annotations.txt": 28,
                      "rgb_0002_annotations.txt": 27, "rgb_0003_annotations.txt": 26,
                      "rgb_0004_annotations.txt": 31}


def test_inspect_data_on_real_cornell(real_data, tmp_path, capsys):
    out = tmp_path / "grid.png"
    assert inspect_data.main(["--dataset", "cornell", "--dataset-path", str(real_data / "cornell"),
                              "--out", str(out)]) == str(out)
    printed = capsys.readouterr().out
    assert "2 samples, 6 rectangles" in printed and "min 3, mean 3.00, max 3" in printed
    assert "skipped rectangles (NaN coordinates): 0" in printed and str(out) in printed
    grid = cv2.imread(str(out))
    assert grid.shape == (240, 640, 3)


# --------------------------------------------------------------------------- writer, multi-object, NaN

def test_write_then_read_cornell_sample(tmp_path):
    rng = np.random.default_rng(0)
    rgb, depth = tiny_sample(rng)
    rects = corners([20, 40], [20, 30], [0.3, -1.2], [18, 12.5], [6, 8])
    negatives = corners([10], [10], [0.0], [5], [5])
    written = write_cornell_sample(tmp_path / "a", 7, rgb=rgb, depth=depth, rectangles=rects, negatives=negatives,
                                   object_ids=np.array([3, 5]))
    assert sorted(os.path.basename(p) for p in written.values()) == [
        "pcd0007cneg.txt", "pcd0007cpos.txt", "pcd0007cpos_ids.txt", "pcd0007d.tiff", "pcd0007r.png"]
    reader = open_dataset("cornell", tmp_path)
    assert reader.names == ["a/pcd0007"]
    s = pickle.loads(pickle.dumps(reader))[0]
    np.testing.assert_array_equal(s.rgb, rgb)
    np.testing.assert_array_equal(s.depth, depth)  # LZW float32 is lossless
    np.testing.assert_array_equal(s.rectangles, rects)
    np.testing.assert_array_equal(s.negatives, negatives)
    np.testing.assert_array_equal(s.object_ids, [3, 5])
    assert s.object_ids.dtype == np.int64


def test_nan_rectangles_skipped_with_their_ids(tmp_path):
    rng = np.random.default_rng(1)
    rgb, depth = tiny_sample(rng)
    rects = corners([10, 20, 30], [10, 20, 30], [0, 0.5, 1], [8, 8, 8], [4, 4, 4])
    rects[1, 2, 0] = np.nan
    write_cornell_sample(tmp_path, 1, rgb=rgb, depth=depth, rectangles=rects, object_ids=np.array([4, 5, 6]))
    s = CornellReader(tmp_path).load(0, rgb=False, depth=False)
    assert s.skipped_rectangles == 1
    np.testing.assert_array_equal(s.rectangles, rects[[0, 2]])
    np.testing.assert_array_equal(s.object_ids, [4, 6])
    assert s.rgb is None and s.depth is None


def test_object_id_count_mismatch(tmp_path):
    rects = corners([10, 20], [10, 20], [0, 0], [8, 8], [4, 4])
    write_cornell_sample(tmp_path, 2, rgb=None, depth=None, rectangles=rects)
    (tmp_path / "pcd0002cpos_ids.txt").write_text("1\n2\n3\n")
    with pytest.raises(DataError, match=r"pcd0002cpos_ids\.txt: 3 object ids, but .*pcd0002cpos\.txt has 2"):
        CornellReader(tmp_path).load(0, rgb=False, depth=False)


def test_open_dataset_registry(tmp_path):
    assert set(READERS) == {"cornell", "jacquard", "cornell-crops"}
    with pytest.raises(ValueError, match="unknown dataset 'nope'.*cornell-crops"):
        open_dataset("nope", tmp_path)
    with pytest.raises(DataError, match="no pcd.*cpos.txt"):
        open_dataset("cornell", tmp_path)


# --------------------------------------------------------------------------- errors

@pytest.mark.parametrize("read, name, text, match", [
    ("cornell", "pcd0001cpos.txt", "1 2\n3 4\n5 6\n7 8\n9 10\n11 12\n",
     r"pcd0001cpos\.txt: line 5: incomplete rectangle, 2 of 4"),
    ("cornell", "pcd0001cpos.txt", "1 2\n3 4\n5 six\n7 8\n", r"pcd0001cpos\.txt: line 3: non-numeric field in '5 six'"),
    ("cornell", "pcd0001cpos.txt", "1 2 3\n", r"pcd0001cpos\.txt: line 1: expected 2 numbers"),
    ("crops", "a.txt", "3 1 2 5 6\n20 1 2 5 6\n", r"a\.txt: line 2: orientation class '20'"),
    ("crops", "a.txt", "3 1 2 5\n", r"a\.txt: line 1: expected 'cls xmin ymin xmax ymax'"),
])
def test_label_file_errors_name_the_file_and_the_line(tmp_path, read, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(DataError, match=match):
        {"cornell": read_rectangles, "crops": read_crop_annotations}[read](path)


def test_an_empty_crop_annotation_file_is_a_crop_without_rectangles(tmp_path):
    path = tmp_path / "a.txt"
    path.write_text("")
    rects, classes = read_crop_annotations(path)
    assert rects.shape == (0, 4, 2) and classes.shape == (0,)


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_images(tmp_path, damage):
    rng = np.random.default_rng(2)
    rgb, depth = tiny_sample(rng)
    written = write_cornell_sample(tmp_path, 3, rgb=rgb, depth=depth, rectangles=np.zeros((0, 4, 2)))
    for role in ("rgb", "depth"):
        data = open(written[role], "rb").read()
        open(written[role], "wb").write(b"not an image" * 8 if damage == "garbage" else data[: len(data) // 2])
    reader = CornellReader(tmp_path)
    with pytest.raises(DataError, match=r"pcd0003r\.png: cannot decode the RGB image"):
        reader.load(0, depth=False)
    with pytest.raises(DataError, match=r"pcd0003d\.tiff: cannot decode the depth image"):
        reader.load(0, rgb=False)


def test_depth_asked_for_but_missing(tmp_path):
    rgb, _ = tiny_sample(np.random.default_rng(3))
    write_cornell_sample(tmp_path, 4, rgb=rgb, depth=None, rectangles=np.zeros((0, 4, 2)))
    reader = CornellReader(tmp_path)
    with pytest.raises(DataError, match=r"pcd0004d\.tiff: depth asked for, but neither this file nor the point "
                                        r"cloud .*pcd0004\.txt exists"):
        reader[0]
    assert reader.load(0, depth=False).rgb.shape == rgb.shape
    os.remove(tmp_path / "pcd0004r.png")
    with pytest.raises(DataError, match=r"pcd0004r\.png: RGB image file does not exist"):
        reader.load(0, depth=False)


def test_jacquard_grasps_file(tmp_path):
    folder = tmp_path / "abc"
    folder.mkdir()
    (folder / "0_abc_grasps.txt").write_text("100.0;50.0;30.0;40.0;10.0\n200;80;-90;20;6\n")
    rgb, depth = tiny_sample(np.random.default_rng(4))
    cv2.imwrite(str(folder / "0_abc_RGB.png"), rgb[:, :, ::-1])
    reader = JacquardReader(tmp_path, use_depth=False)
    s = reader[0]
    assert reader.names == ["abc/0_abc"] and s.rgb.shape == rgb.shape
    np.testing.assert_allclose(s.rectangles.mean(axis=1), [[100, 50], [200, 80]])
    assert same_angle(edge_angle(s.rectangles), np.deg2rad([-30.0, 90.0])).all()  # sign flipped
    np.testing.assert_allclose(np.linalg.norm(s.rectangles[:, 1] - s.rectangles[:, 0], axis=1), [40, 20])  # w
    np.testing.assert_allclose(np.linalg.norm(s.rectangles[:, 2] - s.rectangles[:, 1], axis=1), [10, 6])  # h
    with pytest.raises(DataError, match=r"0_abc_perfect_depth\.tiff: depth image file does not exist"):
        JacquardReader(tmp_path)[0]
    (folder / "0_abc_grasps.txt").write_text("1;2;3;4\n")
    with pytest.raises(DataError, match=r"0_abc_grasps\.txt: line 1: expected 'x;y;theta;w;h'"):
        read_jacquard_grasps(folder / "0_abc_grasps.txt")


# --------------------------------------------------------------------------- point clouds

PCD_HEADER = """# .PCD v.7 - Point Cloud Data file format
VERSION .7
FIELDS x y z rgb index
SIZE 4 4 4 4 4
TYPE F F F F U
COUNT 1 1 1 1 1
WIDTH {n}
HEIGHT 1
VIEWPOINT 0 0 0 1 0 0 0
POINTS {n}
DATA ascii
"""


def write_pcd(path, points):
    lines = [f"{x} {y} {z} 4.2108e+06 {index}" for x, y, z, index in points]
    path.write_text(PCD_HEADER.format(n=len(points)) + "\n".join(lines) + "\n")


def test_pcd_to_depth_and_cornell_depth_command(tmp_path, capsys):
    # millimetres; pixel index -> row index // 640, col index % 640; depth = |(x, y, z)| / 1000
    points = [(30.0, 40.0, 1200.0, 0), (0.0, 0.0, 1000.0, 641), (-20.0, 10.0, 900.0, 640 * 479 + 639)]
    write_pcd(tmp_path / "pcd0005.txt", points)
    depth = read_pcd_depth(tmp_path / "pcd0005.txt")
    assert depth.shape == (480, 640)
    np.testing.assert_allclose(depth[0, 0], np.sqrt(30**2 + 40**2 + 1200**2) / 1000, rtol=1e-6)
    assert depth[1, 1] == 1.0 and np.isclose(depth[479, 639], np.sqrt(20**2 + 10**2 + 900**2) / 1000)
    assert (depth > 0).sum() == 3
    # The reader falls back to the point cloud when no tiff exists.
    write_cornell_sample(tmp_path, 5, rgb=None, depth=None, rectangles=np.zeros((0, 4, 2)))
    from_cloud = CornellReader(tmp_path, use_rgb=False)[0]
    assert from_cloud.paths["depth"] == str(tmp_path / "pcd0005.txt") and (from_cloud.depth > 0).all()
    written = cornell_depth.main([str(tmp_path)])
    assert written == [str(tmp_path / "pcd0005d.tiff")]
    assert "1 depth tiffs written, 0 already present" in capsys.readouterr().out
    from_tiff = CornellReader(tmp_path, use_rgb=False)[0]
    assert from_tiff.paths["depth"] == str(tmp_path / "pcd0005d.tiff")
    np.testing.assert_array_equal(from_tiff.depth, from_cloud.depth)
    assert cornell_depth.main([str(tmp_path)]) == []  # once only


def test_pcd_errors(tmp_path):
    path = tmp_path / "pcd0006.txt"
    write_pcd(path, [(1.0, 2.0, 3.0, 640 * 480)])
    with pytest.raises(DataError, match=r"pcd0006\.txt: line 12: index 307200 is not a pixel of a 480x640"):
        read_pcd_depth(path)
    path.write_text(PCD_HEADER.format(n=1) + "1 2 x 4 5\n")
    with pytest.raises(DataError, match=r"pcd0006\.txt: line 12: non-numeric value"):
        read_pcd_depth(path)
    path.write_text("VERSION .7\n1 2 3 4 5\n")
    with pytest.raises(DataError, match=r"pcd0006\.txt: no 'DATA ascii' line"):
        read_pcd_depth(path)
