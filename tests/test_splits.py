"""Image-wise and object-wise splits, their JSON file, and mapping a split back onto a reader."""

import json

import numpy as np
import pytest

from jaxgrasp.data import CornellReader, DataError
from jaxgrasp.data.cornell import write_cornell_sample
from jaxgrasp.data.splits import Split, image_wise_split, make_split, object_groups, object_wise_split, parse_fractions

NAMES = [f"s{i:03d}" for i in range(40)]


def test_parse_fractions():
    assert parse_fractions("0.7/0.15/0.15") == {"train": 0.7, "val": 0.15, "test": 0.15}
    assert parse_fractions((0.7, 0.3)) == {"train": 0.7, "val": 0.3}
    assert parse_fractions({"a": 0.5, "b": 0.5}) == {"a": 0.5, "b": 0.5}
    with pytest.raises(ValueError, match="sum to"):
        parse_fractions((0.7, 0.2))
    with pytest.raises(ValueError, match=">= 0"):
        parse_fractions((1.2, -0.2))
    with pytest.raises(ValueError, match="2 .* or 3"):
        parse_fractions((0.25,) * 4)


def test_image_wise_split_counts_cover_and_seed():
    parts = image_wise_split(NAMES, (0.7, 0.15, 0.15), seed=3)
    assert [len(v) for v in parts.values()] == [28, 6, 6]
    assert sorted(sum(parts.values(), [])) == NAMES
    assert parts == image_wise_split(NAMES, (0.7, 0.15, 0.15), seed=3)
    assert parts != image_wise_split(NAMES, (0.7, 0.15, 0.15), seed=4)
    assert parts["train"] != NAMES[:28]  # shuffled
    assert [len(v) for v in image_wise_split(NAMES, "0.7/0.3").values()] == [28, 12]


def test_object_wise_without_ids_is_sample_order():
    parts, grouping = object_wise_split(NAMES, (0.7, 0.15, 0.15), seed=9)
    assert grouping == "sample-order"
    assert parts == {"train": NAMES[:28], "val": NAMES[28:34], "test": NAMES[34:]}


def test_object_wise_with_ids_keeps_objects_apart():
    objects = [[i // 4] for i in range(40)]  # ten objects, four views each
    objects[3], objects[4] = [0, 50], [1, 50]  # a scene with objects 0 and 1 joins their groups
    objects[5] = None  # unknown objects: a group of its own
    assert object_groups(objects)[:2] == [[0, 1, 2, 3, 4, 6, 7], [5]]
    parts, grouping = object_wise_split(NAMES, (0.6, 0.2, 0.2), seed=1, objects=objects)
    assert grouping == "object-ids"
    assert sorted(sum(parts.values(), [])) == NAMES
    where = {n: k for k, v in parts.items() for n in v}
    for obj in {v for o in objects if o for v in o}:
        assert len({where[NAMES[i]] for i, o in enumerate(objects) if o and obj in o}) == 1, obj
    assert all(parts.values())


def test_object_groups_union_find():
    assert object_groups([[1], [2], [1, 3], [3], None, [2]]) == [[0, 2, 3], [1, 5], [4]]


def test_scene_local_ids_are_refused():
    with pytest.raises(ValueError, match="one group"):
        object_wise_split(NAMES[:4], (0.5, 0.5), objects=[[0, 1, 2]] * 4)


def test_split_file_round_trip_and_reader_indices(tmp_path):
    rects = np.array([[[1, 1], [5, 1], [5, 3], [1, 3]]], dtype=np.float64)
    for i in range(10):
        write_cornell_sample(tmp_path / "data", i, rgb=None, depth=None, rectangles=rects,
                             object_ids=np.array([i // 2]))
    reader = CornellReader(tmp_path / "data")
    split = make_split(reader, "object", (0.6, 0.2, 0.2), seed=5, dataset="cornell")
    assert split.grouping == "object-ids" and split.dataset_path == str(tmp_path / "data")
    for part in split.names.values():  # pairs (2k, 2k+1) share object k
        assert {int(n[-4:]) // 2 for n in part} .isdisjoint(
            {int(n[-4:]) // 2 for k, v in split.names.items() if v is not part for n in v})
    path = tmp_path / "split.json"
    split.save(path)
    data = json.loads(path.read_text())
    assert data["kind"] == "object" and data["seed"] == 5 and data["counts"] == {"train": 6, "val": 2, "test": 2}
    loaded = Split.load(path)
    assert loaded == split
    idx = loaded.indices(reader, "train")
    assert [reader.names[i] for i in idx] == split.names["train"]
    image = make_split(reader, "image", (0.5, 0.5), seed=0)
    assert image.kind == "image" and image.grouping is None and len(image.names["val"]) == 5


def test_split_file_errors(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(DataError, match=r"bad\.json: not JSON"):
        Split.load(path)
    path.write_text(json.dumps({"format": "jaxgrasp-split", "kind": "image"}))
    with pytest.raises(DataError, match=r"bad\.json: split file lacks seed, fractions, splits"):
        Split.load(path)
    write_cornell_sample(tmp_path / "d", 0, rgb=None, depth=None, rectangles=np.zeros((0, 4, 2)))
    split = Split(kind="image", seed=0, fractions={"train": 1.0}, names={"train": ["other/pcd0001"]})
    with pytest.raises(DataError, match="not in this data set, e.g. 'other/pcd0001'"):
        split.indices(CornellReader(tmp_path / "d"), "train")


def test_ds_rotate_gives_disjoint_validation_folds():
    from jaxgrasp.data.splits import image_wise_split

    names = [f"s{i:02d}" for i in range(20)]
    folds = [set(image_wise_split(names, (0.8, 0.2), seed=3, rotate=r)["val"]) for r in (0.0, 0.2, 0.4, 0.6, 0.8)]
    assert all(len(f) == 4 for f in folds)
    assert set().union(*folds) == set(names)  # five folds cover every sample exactly once
    assert image_wise_split(names, (0.8, 0.2), seed=3, rotate=0.0) == image_wise_split(names, (0.8, 0.2), seed=3)


def write_crop_set(root, sources=12, views=4, empty=("pcd0003r_preprocessed_3",)):
    """A tiny crop-format set: `views` crops of each source photograph; some annotation files empty."""
    import cv2

    (root / "Images").mkdir(parents=True)
    (root / "Annotations").mkdir()
    for s in range(sources):
        for n in range(1, 2 * views, 2):
            name = f"pcd{s:04d}r_preprocessed_{n}"
            cv2.imwrite(str(root / "Images" / f"{name}.png"), np.full((32, 32, 3), s * 10, np.uint8))
            text = "" if name in empty else f"{1 + s % 19} 10 12 20 18\n"
            (root / "Annotations" / f"{name}.txt").write_text(text)
    return root


def test_crops_split_by_source_photograph_by_default(tmp_path):
    from jaxgrasp.data import CornellCropsReader
    from jaxgrasp.data.crops import source_id
    from jaxgrasp.training.config import TrainConfig
    from jaxgrasp.training.data import dataset_and_split

    root = write_crop_set(tmp_path / "crops")
    config = TrainConfig(dataset="cornell-crops", dataset_path=str(root), use_depth=False, use_rgb=True, split=0.75)
    assert config.split_kind is None and config.split_by == "object"
    reader, split = dataset_and_split(config, say=lambda *a: None)
    assert split.kind == "object" and split.grouping == "object-ids"
    where = {}
    for part, names in split.names.items():
        for name in names:
            assert name not in where, f"{name} in two splits"
            where[name] = part
    assert sorted(where) == sorted(reader.names)  # every crop in exactly one split, the empty one included
    for s in range(12):
        assert len({where[n] for n in reader.names if source_id(n) == s}) == 1, f"source {s} in two splits"
    assert [len(v) for v in split.names.values()] == [36, 12]
    assert CornellCropsReader(root).load(0).object_ids.tolist() == [0]  # rectangles carry the source id
    image_wise = TrainConfig(dataset="cornell-crops", dataset_path=str(root), use_depth=False, split_kind="image")
    assert dataset_and_split(image_wise, say=lambda *a: None)[1].kind == "image"
    assert TrainConfig(dataset="cornell").split_by == "image"


def test_real_crops_split_by_source(real_data):
    from jaxgrasp.data import CornellCropsReader
    from jaxgrasp.data.crops import source_id
    from jaxgrasp.data.splits import make_split

    root = real_data / "cornell-crops-train"
    if not root.is_dir():
        pytest.skip(f"{root} not found")
    reader = CornellCropsReader(root)
    split = make_split(reader, kind="object", fractions=(0.7, 0.15, 0.15), seed=0)
    sources = {k: {source_id(n) for n in v} for k, v in split.names.items()}
    assert len(reader) == 2360 and len(set().union(*sources.values())) == 590
    assert not (sources["train"] & sources["val"] or sources["train"] & sources["test"]
                or sources["val"] & sources["test"])
    assert sorted(sum(split.names.values(), [])) == sorted(reader.names)
