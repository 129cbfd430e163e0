"""The habits of GG-CNN and GR-ConvNet users: boolean flags written 0/1, train.evaluate's flags of theirs, and
the Jacquard benchmark output in the pixels of the data set's own images. (The command lines themselves run
in tests/test_training.py, on its tiny checkpoint.)"""

import argparse

import numpy as np
import pytest

from jaxgrasp.data import CornellReader
from jaxgrasp.data.jacquard import jacquard_line, read_jacquard_grasps, write_jacquard_grasps
from jaxgrasp.data.synthetic import generate_dataset
from jaxgrasp.grasp import Grasp
from jaxgrasp.training.config import BoolFlag, TrainConfig, add_flags, from_args


def _parse(argv):
    parser = argparse.ArgumentParser(exit_on_error=False)
    add_flags(parser)
    return from_args(parser.parse_args(argv))


@pytest.mark.parametrize("argv, depth, rgb", [
    (["--use-depth", "1", "--use-rgb", "0"], True, False),  # GG-CNN / GR-ConvNet
    (["--use-depth", "0", "--use-rgb", "1"], False, True),
    (["--use-depth=false", "--use-rgb=YES"], False, True),
    (["--no-use-depth", "--use-rgb"], False, True),  # our switches still work
    (["--use-rgb", "--input-size", "64"], True, True),  # no value: on, and the next flag is a flag
    ([], True, False),
])
def test_boolean_flags_take_0_1_and_the_switches(argv, depth, rgb):
    config = _parse(argv)
    assert (config.use_depth, config.use_rgb) == (depth, rgb)


def test_boolean_flags_refuse_other_values_naming_the_flag(capsys):
    parser = argparse.ArgumentParser()
    add_flags(parser)
    with pytest.raises(SystemExit):
        parser.parse_args(["--use-depth", "2"])
    assert "--use-depth" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser.parse_args(["--no-flip", "1"])
    assert "takes no value" in capsys.readouterr().err
    assert _parse(["--flip", "0", "--resume", "on", "--progress", "no"]).flip is False
    assert sum(isinstance(a, BoolFlag) for a in parser._actions) == sum(
        f.type in (bool, "bool") for f in TrainConfig.__dataclass_fields__.values())


def test_iou_threshold_is_a_run_flag_and_checked():
    assert _parse([]).iou_threshold == 0.25 and _parse(["--iou-threshold", "0.3"]).iou_threshold == 0.3
    with pytest.raises(ValueError, match="--iou-threshold"):
        _parse(["--iou-threshold", "1.5"])


def test_evaluate_split_takes_a_fraction_and_refuses_augment(capsys):
    from train.evaluate import main, split_arg

    assert split_arg("val") == "val" and split_arg("test") == "test" and split_arg("0.9") == 0.9
    with pytest.raises(argparse.ArgumentTypeError, match="training fraction"):
        split_arg("1.5")
    with pytest.raises(SystemExit):
        main(["--augment"])
    assert "unaugmented" in capsys.readouterr().err


def test_jacquard_line_is_the_inverse_of_the_reader(tmp_path):
    grasps = [Grasp(512.25, 300.5, np.radians(30.0), 80.0, 20.0), Grasp(10.0, 1000.0, np.radians(-75.5), 41.5, 12.0)]
    assert jacquard_line(grasps[0]) == "512.25;300.50;-30.00;80.00;20.00"  # theta: minus our angle, degrees
    back = read_jacquard_grasps(write_jacquard_grasps(tmp_path / "0_x_grasps.txt", grasps))
    for g, r in zip(grasps, back):
        np.testing.assert_allclose(r, g.to_rectangle(), atol=0.02)


def test_jacquard_output_is_in_the_frame_of_the_image(tmp_path):
    """The evaluation loader's own rectangles (in network-input pixels, as the network sees its labels), written
    as each image's best grasp, come out where the data set's label is in the image: `input_matrix` inverts
    the loader's crop and resize, it does not merely invert itself."""
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import make_loader
    from jaxgrasp.training.predictions import write_jacquard_output

    generate_dataset(tmp_path / "data", 3, seed=3)
    reader = CornellReader(tmp_path / "data")
    config = TrainConfig(dataset="cornell", dataset_path=str(tmp_path / "data"), input_size=96, crop_size=240)
    loader = make_loader(reader, None, PipelineConfig.from_train(config), train=False)
    records = []
    try:
        for batch in loader:
            for row in np.flatnonzero(np.asarray(batch["valid"])):
                in_input = Grasp.from_rectangle(np.asarray(batch["rectangles"][row][0], np.float64), quality=0.9)
                records.append({"index": int(batch["index"][row]), "grasps": [in_input, Grasp(1, 1, 0, 5, 5)]})
    finally:
        getattr(loader, "close", lambda: None)()
    assert sorted(r["index"] for r in records) == list(range(len(reader)))
    single = write_jacquard_output(tmp_path / "out.txt", reader, records, config)
    lines = single.read_text().splitlines()
    assert lines[::2] == [reader.names[r["index"]].rsplit("/", 1)[-1] for r in records]  # only the best is written
    folder = write_jacquard_output(f"{tmp_path / 'per-image'}/", reader, records, config)  # a folder: per image
    for r in records:
        (back,) = read_jacquard_grasps(folder / f"{reader.names[r['index']]}.txt")
        label = Grasp.from_rectangle(np.asarray(reader[r["index"]].rectangles[0], np.float64))
        got = Grasp.from_rectangle(back)
        assert abs(got.x - label.x) < 0.05 and abs(got.y - label.y) < 0.05, (r["index"], got, label)
        assert got.width == pytest.approx(label.width, abs=0.05) and got.length == pytest.approx(label.length, abs=0.05)
        assert abs((got.angle - label.angle + np.pi / 2) % np.pi - np.pi / 2) < 1e-3


def test_vis_without_a_display_says_where_the_png_is(tmp_path, monkeypatch):
    from jaxgrasp.training import predictions

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(predictions.sys, "platform", "linux")
    said = []
    assert predictions.show_figure(tmp_path / "f.png", say=said.append) is False
    assert "no display" in said[0] and str(tmp_path / "f.png") in said[0]


def test_licence_and_citation_match_the_package():
    import pathlib
    import re

    repo = pathlib.Path(__file__).resolve().parents[1]
    pyproject = (repo / "pyproject.toml").read_text()
    licence = re.search(r'^license = \{ text = "([^"]+)" \}', pyproject, re.M).group(1)
    version = re.search(r'^version = "([^"]+)"', pyproject, re.M).group(1)
    text = (repo / "LICENSE").read_text()
    assert licence == "Apache-2.0" and "Apache License\n                           Version 2.0, January 2004" in text
    assert "END OF TERMS AND CONDITIONS" in text  # the full text, not a notice
    cff = (repo / "CITATION.cff").read_text()
    assert re.search(rf"^license: {licence}$", cff, re.M) and re.search(rf"^version: {re.escape(version)}$", cff, re.M)
    assert "doi: 10.3390/s23135826" in cff and "Research on Small Sample Multi-Target Grasping Technology" in cff
