"""A crop set trains with its own frame size by default; a crop larger than its frames names the way out."""

import numpy as np
import pytest

from jaxgrasp.commands.pretrain import parse_config


def write_crops(root, count=2, side=224):
    import cv2

    (root / "Images").mkdir(parents=True)
    (root / "Annotations").mkdir()
    for i in range(count):
        name = f"pcd{i:04d}r_preprocessed_1"
        cv2.imwrite(str(root / "Images" / f"{name}.png"), np.full((side, side, 3), 40 + 30 * i, np.uint8))
        (root / "Annotations" / f"{name}.txt").write_text("10 90 100 130 120\n")
    return root


def test_the_crop_set_uses_its_own_frame_size_unless_told_otherwise(tmp_path):
    from jaxgrasp.data import CornellCropsReader
    from jaxgrasp.training.loop import check_first_frame

    root = write_crops(tmp_path / "crops")
    flags = ["--dataset", "cornell-crops", "--dataset-path", str(root), "--use-rgb", "--no-use-depth"]
    config = parse_config(flags)  # the command line, without --crop-size
    assert config.crop_size == 224
    reader = CornellCropsReader(root)
    check_first_frame(config, reader, [0])  # no error: the crop fits the frames
    assert parse_config(flags + ["--crop-size", "200"]).crop_size == 200  # a flag still wins
    assert parse_config(["--recipe", "cornell-crops", "--dataset-path", str(root)]).crop_size == 224
    assert parse_config([]).crop_size == 300  # other data sets keep GG-CNN's 300 px


def test_a_crop_larger_than_the_crop_sets_frames_names_the_recipe(tmp_path):
    from jaxgrasp.data import CornellCropsReader
    from jaxgrasp.training.loop import check_first_frame

    root = write_crops(tmp_path / "crops", side=160)
    config = parse_config(["--dataset", "cornell-crops", "--dataset-path", str(root), "--use-rgb", "--no-use-depth"])
    with pytest.raises(ValueError, match=r"--crop-size 224 is larger than the frames .*160x160.*pcd0000r_preprocessed_1"
                                         r".*--crop-size 160 or less.*--recipe cornell-crops"):
        check_first_frame(config, CornellCropsReader(root), [0])
