"""train.evaluate writes its PNG where it says: beside --json, into --out, or a shipped model's own folder,
never loose into the working directory."""

import pathlib

import pytest

from tests.test_crop_defaults import write_crops

MODEL = "cbam-aspp-squeezenet-cornell-rgb"


@pytest.fixture()
def crops(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    return write_crops(tmp_path / "crops", count=2)


def _evaluate(crops, *extra):
    from jaxgrasp.commands.evaluate import main

    return main(["--ckpt", f"pretrained:{MODEL}", "--dataset", "cornell-crops", "--dataset-path", str(crops),
                 "--figure-samples", "1", "--batch-size", "2", *extra])


@pytest.mark.slow
def test_the_figure_of_a_shipped_model_goes_to_a_stated_folder(crops, tmp_path, capsys):
    metrics = _evaluate(crops, "--figure", "mine.png")  # an explicit file: no default folder made
    assert pathlib.Path(metrics["figure"]) == tmp_path / "mine.png" and not (tmp_path / f"{MODEL}.evaluate").exists()
    (tmp_path / "mine.png").unlink()

    metrics = _evaluate(crops)
    png = tmp_path / f"{MODEL}.evaluate" / f"{MODEL}.eval.png"
    assert pathlib.Path(metrics["figure"]) == png and png.stat().st_size > 1000
    assert f"figure: {png}" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.png"))  # the working directory gains no loose file

    metrics = _evaluate(crops, "--json", "results/m.json")
    assert pathlib.Path(metrics["figure"]) == tmp_path / "results" / f"{MODEL}.eval.png"
    assert (tmp_path / "results" / "m.json").is_file() and pathlib.Path(metrics["figure"]).is_file()

    metrics = _evaluate(crops, "--out", "figs", "--json", "results/m2.json")  # --out wins over the JSON's folder
    assert pathlib.Path(metrics["figure"]) == tmp_path / "figs" / f"{MODEL}.eval.png"
    assert f"figure: {tmp_path / 'figs' / f'{MODEL}.eval.png'}" in capsys.readouterr().out
    assert not list(tmp_path.glob("*.png"))


@pytest.mark.slow
def test_a_split_file_for_another_data_set_scores_its_part_only(crops, tmp_path):
    """--dataset-path with --split-file scores the named part of that file, not every sample of the folder."""
    from jaxgrasp.data.splits import Split

    names = {"train": ["pcd0000r_preprocessed_1"], "val": [], "test": ["pcd0001r_preprocessed_1"]}
    Split("object", 0, {"train": 0.5, "val": 0.0, "test": 0.5}, names).save(tmp_path / "split.json")
    metrics = _evaluate(crops, "--split-file", "split.json", "--split", "test", "--figure", "t.png")
    assert (metrics["split"], metrics["samples"]) == ("test", 1)
    assert metrics["per_image_name"] == ["pcd0001r_preprocessed_1"]
    everything = _evaluate(crops, "--figure", "a.png")  # no split named for the folder: every crop
    assert (everything["split"], everything["samples"]) == ("all", 2)


@pytest.mark.slow
def test_the_top1_interval_resamples_whole_photographs(real_data, tmp_path, monkeypatch, capsys):
    """The crops of one photograph share its number as object id: the interval draws photographs, not crops."""
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    from jaxgrasp.data.crops import source_id
    from jaxgrasp.training.intervals import bootstrap_interval

    source, root = real_data / "cornell-crops-train", tmp_path / "some"
    for folder, suffix in (("Images", ".png"), ("Annotations", ".txt")):
        (root / folder).mkdir(parents=True)
        for path in sorted((source / folder).glob(f"pcd010?r_*{suffix}")):
            (root / folder / path.name).symlink_to(path)
    photographs = {source_id(path.stem) for path in (root / "Images").iterdir()}
    metrics = _evaluate(root, "--figure", str(tmp_path / "v.png"))
    assert metrics["val_images"] > len(photographs) > 3
    assert (metrics["val_interval_groups"], metrics["val_interval_unit"]) == (
        len(photographs), "groups of images sharing an object id")
    low, high = metrics["val_accuracy_interval"]
    by_photograph = [source_id(name) for name in metrics["per_image_name"]]
    assert (low, high) == bootstrap_interval(metrics["per_image_top1"], by_photograph)
    assert low <= metrics["val_accuracy"] <= high
    assert f"top-1 95% interval {low:.3f}-{high:.3f}" in capsys.readouterr().out
