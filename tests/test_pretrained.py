"""The models shipped in jaxgrasp/pretrained: registry, sha256, loading by name, and real-frame sanity checks."""

import json
import pathlib
import shutil

import jax
import numpy as np
import pytest

from jaxgrasp import models, pretrained
from jaxgrasp.checkpoint import pretrained_checkpoint, read_checkpoint, resolve


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("name", pretrained.names())
def test_each_shipped_model_loads_and_its_sha256_holds(name):
    entry = pretrained.get(name)
    assert pretrained.sha256_of(entry.path) == entry.sha256
    members = entry.network["options"].get("members", 1)  # an ensemble holds one network per member
    assert entry.path.stat().st_size < 2_000_000 * members  # small enough for the wheel and the repository
    if entry.licence_file:
        assert (pretrained.HERE / entry.licence_file).is_file()
    _, variables = pretrained.load_variables(name)
    model = models.build(entry.network["name"], **entry.network.get("options", {}))
    want = jax.tree_util.tree_map(lambda a: (a.shape, str(a.dtype)), models.abstract_variables(model))
    got = jax.tree_util.tree_map(lambda a: (a.shape, str(a.dtype)), variables)
    assert got == want
    assert pretrained.get(pretrained.PREFIX + name) is entry


def test_unknown_and_damaged_models_are_refused(tmp_path, monkeypatch, cache):
    with pytest.raises(pretrained.PretrainedError, match="no pretrained model 'nope'.*squeezenet-cornell-depth"):
        pretrained.get("pretrained:nope")
    name = "squeezenet-cornell-depth"
    copy = tmp_path / "pkg"
    copy.mkdir()
    shutil.copy(pretrained.get(name).path, copy)
    monkeypatch.setattr(pretrained, "HERE", copy)
    data = bytearray((copy / pretrained.get(name).file).read_bytes())
    data[len(data) // 2] ^= 0xFF
    (copy / pretrained.get(name).file).write_bytes(bytes(data))
    with pytest.raises(pretrained.PretrainedError, match="sha256 .* damaged or was replaced"):
        pretrained_checkpoint(name)
    (copy / pretrained.get(name).file).unlink()
    with pytest.raises(pretrained.PretrainedError, match="missing from the install"):
        pretrained.load_variables(name)
    assert not cache.exists() or not any(cache.rglob("*.ckpt"))  # nothing half-written into the cache


def test_a_shipped_model_is_told_from_a_directory_in_one_place(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "run.ckpt").mkdir()
    ref = pretrained.reference("cbam-aspp-squeezenet-cornell-rgb")
    assert ref == pretrained.reference(ref) == "pretrained:cbam-aspp-squeezenet-cornell-rgb"
    assert pretrained.name_of(ref) == "cbam-aspp-squeezenet-cornell-rgb" and pretrained.name_of("run.ckpt") is None
    assert pretrained.findable(ref) and pretrained.findable("run.ckpt") and not pretrained.findable("nope.ckpt")
    # outputs named after a shipped model go to the working directory, never into the package
    assert pretrained.output_stem(ref) == tmp_path / "cbam-aspp-squeezenet-cornell-rgb"
    assert pretrained.output_stem("run.ckpt") == tmp_path / "run.ckpt"
    assert resolve("run.ckpt") == pathlib.Path("run.ckpt")


def test_the_cache_checkpoint_is_written_once_and_restores_the_shipped_variables(cache):
    name = "squeezenet-cornell-depth"
    path = resolve(pretrained.PREFIX + name)
    assert resolve(path) == path and resolve("checkpoints/x.ckpt") == pathlib.Path("checkpoints/x.ckpt")
    stamp = sorted(p.stat().st_mtime_ns for p in cache.rglob("*") if p.is_file())
    assert pretrained_checkpoint(name) == pretrained_checkpoint(name)
    assert sorted(p.stat().st_mtime_ns for p in cache.rglob("*") if p.is_file()) == stamp  # reused, not rewritten
    checkpoint = read_checkpoint(pretrained.PREFIX + name)  # the one reader takes the name itself
    network, variables, config = checkpoint.network, checkpoint.variables, checkpoint.config
    assert checkpoint.directory == path and network == dict(pretrained.get(name).network)
    assert config["input_size"] == 300 and config["use_depth"] and not config["use_rgb"]
    _, shipped = pretrained.load_variables(name)
    for a, b in zip(jax.tree_util.tree_leaves(variables), jax.tree_util.tree_leaves(shipped)):
        np.testing.assert_array_equal(np.asarray(a), b)


@pytest.mark.slow
def test_authors_depth_model_grasps_the_real_cornell_frames(real_data, cache):
    """The authors' protocol (GG-CNN's label-centred 300 px crop): the best grasp is correct on both frames."""
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    metrics = evaluate_checkpoint("pretrained:squeezenet-cornell-depth", step="latest",
                                  dataset="cornell", dataset_path=str(real_data / "cornell"), crop="label-centre",
                                  say=lambda *a: None)
    assert metrics["val_images"] == 2 and metrics["per_image_top1"] == [True, True]


def test_the_rgb_crop_model_cuts_frames_as_its_crops_were_cut(cache):
    """A crop is a 320 px window of the 640x480 photograph resized to 224: the model trained on 224 px crops
    cuts 320 px from a camera frame (the checkpoint's input spec), and its data config keeps the crops' 224."""
    from jaxgrasp.data.crops import CornellCropsReader
    from jaxgrasp.frames import checkpoint_input_spec, input_spec_from_config

    checkpoint = read_checkpoint(pretrained.PREFIX + "cbam-aspp-squeezenet-cornell-rgb", variables=False)
    spec, source = checkpoint_input_spec(checkpoint.input, checkpoint.config)
    assert (spec.channels, spec.crop_size, spec.input_size, source) == (("rgb",), 320, 128, "checkpoint input spec")
    assert checkpoint.config["crop_size"] == 224 and checkpoint.config["dataset"] == "cornell-crops"
    recorded, _ = input_spec_from_config(checkpoint.config, CornellCropsReader.frame_scale)  # what fit records
    assert recorded == spec


@pytest.fixture(scope="module")
def rgb_detector():
    from jaxgrasp.detect import GraspDetector

    return GraspDetector.pretrained("cbam-aspp-squeezenet-cornell-rgb")


def _best_is_correct(detector, real_data, name):
    from jaxgrasp.data.cornell import CornellReader
    from jaxgrasp.grasp import grasp_correct

    reader = CornellReader(real_data / "cornell", use_depth=False, use_rgb=True)
    sample = reader[reader.names.index(f"01/{name}")]
    best = detector.detect(rgb=sample.rgb, max_grasps=1)
    assert best, f"no grasp on {name}"
    return grasp_correct(best[0], sample.rectangles)


@pytest.mark.slow
def test_rgb_model_grasps_the_real_cornell_frame_of_a_training_source(real_data, rgb_detector):
    """pcd0100: its crops are in the model's training part (the by-source split put pcd0101 in validation),
    so this checks the frame path (320 px centre crop, resize, decode, back to frame pixels), not
    generalisation."""
    assert _best_is_correct(rgb_detector, real_data, "pcd0100")


@pytest.mark.slow
def test_rgb_model_grasps_the_real_cornell_frame_of_a_validation_source(real_data, rgb_detector):
    """pcd0101's crops are in the model's validation part. Its best grasp missed (place) while the decoder read
    the regressed quality map; on the class head's grasp probability it is correct (about 86% of validation
    crops are)."""
    assert _best_is_correct(rgb_detector, real_data, "pcd0101")


@pytest.mark.slow
def test_predict_runs_a_shipped_model_by_name_on_a_real_photograph(real_data, rgb_detector, tmp_path, capsys):
    from train import predict

    rc = predict.main(["--pretrained", "cbam-aspp-squeezenet-cornell-rgb", "--rgb",
                       str(real_data / "cornell" / "01" / "pcd0100r.png"), "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0 and "320-px centre crop resized to 128 px (rgb)" in out, out
    record = json.loads((tmp_path / "pcd0100r.grasps.json").read_text())
    from jaxgrasp.data.cornell import CornellReader
    from jaxgrasp.data.images import read_rgb
    from jaxgrasp.grasp import Grasp, grasp_correct

    # the command's grasps are the detector's on the same photograph, and the best one is right
    want = rgb_detector.detect(rgb=read_rgb(real_data / "cornell" / "01" / "pcd0100r.png"), max_grasps=5)
    assert len(record["grasps"]) == len(want) > 0
    for got, g in zip(record["grasps"], want):
        assert [got[k] for k in ("x", "y", "angle", "width", "length", "quality")] == pytest.approx(
            [g.x, g.y, g.angle, g.width, g.length, g.quality], abs=1e-6)
    labels = CornellReader(real_data / "cornell", use_depth=False, use_rgb=True)
    best = Grasp(**{k: record["grasps"][0][k] for k in ("x", "y", "angle", "width", "length", "quality")})
    assert grasp_correct(best, labels[labels.names.index("01/pcd0100")].rectangles)
    assert record["frame_shape"][:2] == [480, 640]
    assert read_rgb(tmp_path / "pcd0100r.grasps.png").shape == (480, 640, 3)  # the photograph, drawn on


@pytest.mark.slow
def test_quickstart_notebook_runs_top_to_bottom(real_data, rgb_detector, tmp_path, monkeypatch):
    """notebooks/quickstart.ipynb: a shipped model by name on a real frame (grasps and maps drawn), a few
    fine-tuning steps from it on real crops, an ONNX export that runs without JAX."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("onnxruntime")
    from conftest import REPO, SHARED

    monkeypatch.setenv("JAXGRASP_SHARED", str(SHARED))
    monkeypatch.setenv("JAXGRASP_QUICKSTART_OUT", str(tmp_path))
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    nb = nbformat.read(REPO / "notebooks" / "quickstart.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(REPO)}}).execute()
    outputs = ["".join(o.get("text", "") for o in c.outputs if o.get("name") == "stdout")
               for c in nb.cells if c.cell_type == "code"]
    registry, grasps, finetuned, exported = (text.splitlines() for text in outputs)
    assert registry == [f"{n}: {m.network['name']}, input {dict(m.input)}, measured {dict(m.accuracy)}"
                        for n, m in ((n, pretrained.get(n)) for n in pretrained.names())]

    # the notebook's grasps are the shipped model's on pcd0100 (printed rounded), and the best one is right
    import re

    from jaxgrasp.data.cornell import CornellReader
    from jaxgrasp.detect import GraspDetector
    from jaxgrasp.export import TOLERANCE
    from jaxgrasp.grasp import grasp_correct

    reader = CornellReader(real_data / "cornell", use_depth=False, use_rgb=True)
    sample = reader[reader.names.index("01/pcd0100")]
    want = rgb_detector.detect_frame(rgb=sample.rgb, max_grasps=3).grasps
    n = r"([-+]?[0-9.]+)"
    pattern = re.compile(rf"centre \({n}, {n}\) px, angle {n} deg, opening {n} px, quality {n}")
    assert len(grasps) == len(want) > 0 and grasp_correct(want[0], sample.rectangles)
    for line, g in zip(grasps, want):
        x, y, angle, width, quality = map(float, pattern.fullmatch(line).groups())
        assert [x, y, angle, width] == pytest.approx([g.x, g.y, np.degrees(g.angle), g.width], abs=0.5 + 1e-6), line
        assert quality == pytest.approx(g.quality, abs=0.005 + 1e-9), line

    crops = sorted((real_data / "cornell-crops-train" / "Annotations").glob("pcd010[0-3]r_*.txt"))
    assert finetuned[0] == f"{len(crops)} crops" and len(crops) > 4
    assert finetuned[-1] == f"fine-tuned: {tmp_path / 'finetuned.ckpt'}" and (tmp_path / "finetuned.ckpt").is_dir()
    diff = float(re.search(r"max abs difference to JAX ([0-9.e+-]+)\)", exported[0]).group(1))
    assert exported[0].startswith(f"wrote {tmp_path / 'finetuned.onnx'} ") and diff <= TOLERANCE
    robot = GraspDetector.from_export(tmp_path / "finetuned.onnx")
    assert exported[1] == f"grasps from the export: {len(robot.detect(rgb=sample.rgb, max_grasps=3))}"
    from jaxgrasp.data.images import read_rgb

    assert read_rgb(tmp_path / "detection.png").ndim == 3  # the figure the cell drew, readable


def test_every_entry_point_takes_a_shipped_model_by_name(cache, tmp_path, capsys):
    """finetune --init, export --ckpt (and evaluate, predict: above) route pretrained:NAME to the one reader;
    an unknown name is one clear line."""
    from train import export, finetune

    config, init = finetune.parse(["--init", "pretrained:squeezenet-cornell-depth", "--outdir", str(tmp_path)])
    assert config.network == "squeezenet" and config.head == "regression" and init.network["name"] == "squeezenet"
    assert init.directory == pretrained_checkpoint("squeezenet-cornell-depth")
    assert export.main(["--ckpt", "pretrained:nope"]) == 2
    assert "no pretrained model 'nope'; the package ships" in capsys.readouterr().err


def test_a_recipe_replaces_defaults_and_flags_still_win():
    import argparse

    from jaxgrasp.training.config import add_flags, from_args
    from jaxgrasp.training.recipes import RECIPES, parse_with_recipe

    parser = argparse.ArgumentParser()
    add_flags(parser)
    config = from_args(parse_with_recipe(parser, ["--recipe", "cornell-crops", "--epochs", "2"]))
    assert (config.recipe, config.dataset, config.use_rgb, config.use_depth, config.crop_size) == \
        ("cornell-crops", "cornell-crops", True, False, 224)
    assert config.epochs == 2 and config.batches_per_epoch * config.batch_size * RECIPES["cornell-crops"]["epochs"] \
        == 18_880  # the issue's budget
    assert config.split_by == "object"  # by source photograph
    with pytest.raises(SystemExit):
        parse_with_recipe(parser, ["--recipe", "nope"])


def test_reproduce_trains_a_seed_once_then_scores_it_again(real_data, tmp_path, capsys):
    """benchmarks.reproduce_pretrained --quick: a seed is trained once; run again, the finished seed is scored
    again with today's decoder (its whole validation split), not retrained (until 2026-12-21 it looked for its
    metrics in the wrong folder and trained again); the verdict is the 2-sd rule."""
    from benchmarks import reproduce_pretrained as rp

    args = ["--quick", "--seeds", "0", "--out", str(tmp_path), "--dataset-path",
            str(real_data / "cornell-crops-train")]
    assert rp.main(args) == 0
    trained = json.loads((tmp_path / "reproduce.json").read_text())["seeds"]["0"]
    rows = (tmp_path / "seed0.logs" / "metrics.jsonl").read_text()
    assert trained["val_accuracy"] == json.loads(rows.splitlines()[-1])["val_accuracy"]
    capsys.readouterr()
    assert rp.main(args) == 0
    assert "seed 0: finished earlier" in capsys.readouterr().out
    assert (tmp_path / "seed0.logs" / "metrics.jsonl").read_text() == rows  # not trained again
    rescored = json.loads((tmp_path / "reproduce.json").read_text())["seeds"]["0"]
    # the whole by-source validation split (118 sources x 4 crops), not the 2 batches the quick run validated on
    assert rescored["samples"] == 472 and rescored["split"] == "val"
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    direct = evaluate_checkpoint(tmp_path / "seed0.ckpt", step="latest", split="val", say=lambda text: None,
                                 progress=False)
    for key in ("samples", "val_accuracy", "val_top5_accuracy", "val_top1_angle_ok", "val_top1_place_ok",
                "per_image_top1"):
        assert rescored[key] == direct[key], key
    assert rp.verdict(0.86, [0.84, 0.80])[0] and not rp.verdict(0.95, [0.84, 0.83])[0]
    assert "within the seeds' range widened by 2 sd [0.743, 0.897]" in rp.verdict(0.86, [0.84, 0.80])[1]
