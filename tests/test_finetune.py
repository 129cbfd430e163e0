"""Fine-tuning through the one training loop on tiny multi-object runs: frozen leaves bit for bit, trainable
ones moved, unfreezing and resuming, the train.finetune command and the param_tree notebook.

(A checkpoint that does not fit the network fails in `transfer.load_pretrained`, which fit calls first
thing; tests/test_transfer.py checks that message without paying for a training run here.)"""

import contextlib
import dataclasses
import json
import pathlib

import jax
import numpy as np
import pytest

from jaxgrasp import models, paths
from jaxgrasp.checkpoint import CheckpointStore, read_checkpoint, save_variables
from jaxgrasp.data.synthetic import generate_dataset
from jaxgrasp.training import loop
from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint
from jaxgrasp.training.config import TrainConfig

REPO = pathlib.Path(__file__).resolve().parents[1]
BACKBONE = {"stem", "fire2", "fire3", "fire4", "fire5", "fire6", "fire7", "fire8", "fire9"}


def _quiet(*_args, **_kw):
    pass


@pytest.fixture(scope="module")
def multi_root(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("multi")
    generate_dataset(root, 12, seed=3, multi=True)
    return root


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory) -> pathlib.Path:
    """A checkpoint as train.import_torch writes one (variables and network), with random non-trivial values
    (BatchNorm statistics too), so that a statistic the fine-tuning touches cannot stay equal by chance."""
    model = models.build("squeezenet")
    directory = tmp_path_factory.mktemp("pretrained") / "pre.ckpt"
    save_variables(directory, jax.device_get(models.random_variables(model, 11)), models.describe(model))
    return directory


def _config(root, outdir, **overrides) -> TrainConfig:
    base = dict(dataset="cornell", dataset_path=str(root), network="squeezenet", head="regression", input_size=64,
                crop_size=200, batch_size=4, epochs=1, batches_per_epoch=3, val_batches=1, lr=3e-3,
                lr_schedule="constant", split=0.7, top_k=5, outdir=str(outdir), ckpt_name="multi.ckpt", progress=False,
                seed=1)
    base.update(overrides)
    return TrainConfig(**base)


def _flat(variables):
    return {k: np.asarray(v) for k, v in paths.flatten(jax.device_get(variables)).items()}


FINETUNE = dict(freeze=("stem", "fire[2-8]"), reinit=("head",), unfreeze_after=1, epochs=2, batches_per_epoch=2)


@contextlib.contextmanager
def counting_opens():
    """The directories of every CheckpointStore opened inside the block (absolute paths)."""
    opened = []
    real = CheckpointStore.__init__

    def spy(self, directory, *args, **kw):
        opened.append(pathlib.Path(directory).absolute())
        real(self, directory, *args, **kw)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(CheckpointStore, "__init__", spy)
        yield opened


OPENS = {}  # fixture -> how often it opened the --init checkpoint


@pytest.fixture(scope="module")
def finetuned(multi_root, pretrained, tmp_path_factory):
    """stem and fire2..fire8 frozen for one epoch (fire9 trains, BatchNorm statistics included), the head
    re-initialised; all of it trains in the second epoch."""
    config = _config(multi_root, tmp_path_factory.mktemp("ft"), init=str(pretrained), **FINETUNE)
    with counting_opens() as opened:
        result = loop.fit(config, say=_quiet)
    OPENS["fit"] = opened.count(pretrained.absolute())
    return config, result


def test_frozen_leaves_are_bit_identical_and_trainable_ones_moved(finetuned, pretrained):
    config, result = finetuned
    ckpt = _flat(read_checkpoint(pretrained).variables)
    fresh = _flat(models.init_variables(models.build("squeezenet"), jax.random.key(config.seed)))
    epoch1 = _flat(read_checkpoint(result.ckpt_dir, 2).variables)  # the end of the frozen epoch
    frozen_modules = BACKBONE - {"fire9"}
    counts = {"frozen": 0, "moved": 0}
    for path, value in epoch1.items():
        module = path.split("/")[1]
        if module in frozen_modules:
            assert value.tobytes() == ckpt[path].tobytes(), path  # bit for bit, BatchNorm statistics included
            counts["frozen"] += 1
        else:
            start = ckpt[path] if module == "fire9" else fresh[path]
            assert not np.array_equal(value, start), f"{path} did not move"
            counts["moved"] += 1
    assert counts == {"frozen": 132, "moved": 28}  # fire9: 12 params + 6 statistics, head: 10 params
    for path in [p for p in epoch1 if p.split("/")[1] not in BACKBONE]:
        assert not np.array_equal(fresh[path], ckpt[path]), path  # the re-initialised head is not the checkpoint's


def test_unfreeze_after_trains_the_frozen_part_from_then_on(finetuned, pretrained):
    _, result = finetuned
    ckpt, epoch1 = _flat(read_checkpoint(pretrained).variables), _flat(read_checkpoint(result.ckpt_dir, 2).variables)
    final = _flat(result.state.variables)
    latest = _flat(read_checkpoint(result.ckpt_dir, "latest").variables)
    np.testing.assert_array_equal(latest["params/stem/conv/kernel"], final["params/stem/conv/kernel"])
    for path, value in final.items():
        assert not np.array_equal(value, epoch1[path]), f"{path} did not move in the unfrozen epoch"
    assert not np.array_equal(final["batch_stats/stem/bn/mean"], ckpt["batch_stats/stem/bn/mean"])


def test_finetuning_logs_object_metrics_and_records_the_transfer_settings(finetuned):
    config, result = finetuned
    rows = [json.loads(line) for line in (result.log_dir / "metrics.jsonl").read_text().splitlines()]
    # the logged numbers are those of the final checkpoint, scored again by a separate evaluation
    again = evaluate_checkpoint(result.ckpt_dir, step="latest", split="val", say=_quiet, progress=False)
    for key in ("val_loss", "val_accuracy", "val_top5_accuracy", "val_object_accuracy", "val_object_top5_accuracy",
                "val_scene_accuracy", "val_scene_top5_accuracy", "val_objects", "val_images"):
        assert rows[-1][key] == pytest.approx(result.metrics[key], rel=1e-6), key
        assert rows[-1][key] == pytest.approx(again[key], rel=1e-5), key
    # per object: the top-1 hits of the separate evaluation, object by object, give the logged accuracy
    hits = [hit for image in again["per_image_objects_top1"] if image is not None for hit in image]
    assert len(hits) == rows[-1]["val_objects"] and np.mean(hits) == pytest.approx(rows[-1]["val_object_accuracy"])
    assert rows[-1]["val_objects"] > rows[-1]["val_images"]  # several objects per scene (in the 200 px crop)
    stored = CheckpointStore(result.ckpt_dir, read_only=True).read_json("config")
    assert stored["freeze"] == ["stem", "fire[2-8]"] and stored["reinit"] == ["head"]
    assert stored["init"] == config.init and stored["unfreeze_after"] == 1


def test_a_run_resumed_where_it_unfreezes_equals_the_uninterrupted_one(finetuned, tmp_path):
    config, whole = finetuned

    def interrupt_after_first_epoch(message):
        if message.startswith("epoch 1/"):
            raise KeyboardInterrupt

    interrupted = dataclasses.replace(config, outdir=str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        loop.fit(interrupted, say=interrupt_after_first_epoch)
    messages = []
    resumed = loop.fit(dataclasses.replace(interrupted, resume=True), say=messages.append)
    assert any(m.startswith("resumed ") for m in messages) and any("train from now on" in m for m in messages)
    for x, y in zip(jax.tree_util.tree_leaves(jax.device_get(whole.state.train_items())),
                    jax.tree_util.tree_leaves(jax.device_get(resumed.state.train_items()))):
        np.testing.assert_array_equal(x, y)
    final = _flat(whole.state.variables)
    for path, value in _flat(resumed.state.variables).items():
        np.testing.assert_array_equal(value, final[path])


@pytest.fixture(scope="module")
def command_run(pretrained, multi_root, tmp_path_factory):
    """train.finetune on the tiny set; the optimisation flags equal FINETUNE's so that its train step is the
    one the `finetuned` run compiled (the persistent cache serves it). The default freeze and reinit are
    checked by parsing alone."""
    from train import finetune

    out = tmp_path_factory.mktemp("cmd")
    argv = ["--init", str(pretrained), "--dataset", "cornell", "--dataset-path", str(multi_root), "--input-size",
            "64", "--crop-size", "200", "--batch-size", "4", "--epochs", "1", "--batches-per-epoch", "2",
            "--val-batches", "1", "--top-k", "5", "--lr", "3e-3", "--lr-schedule", "constant",
            "--freeze", *FINETUNE["freeze"], "--unfreeze-after", "1", "--no-progress", "--outdir", str(out)]
    with counting_opens() as opened:
        ran = finetune.main(argv)
    OPENS["train.finetune"] = opened.count(pretrained.absolute())
    return out, ran


def test_a_run_opens_the_init_checkpoint_once(finetuned, command_run):
    """fit reads --init once (network, variables) and hands the tree to load_pretrained; train.finetune reads
    it once for its defaults and passes it on."""
    assert OPENS == {"fit": 1, "train.finetune": 1}


def test_finetune_defaults_and_network_from_the_init_checkpoint(pretrained):
    from train import finetune

    config = finetune.parse_config(["--init", str(pretrained)])
    assert (config.dataset, config.synthetic_multi, config.synthetic_count, config.split) == (
        "synthetic", True, 60, 0.7)
    assert (config.freeze, config.reinit, config.ckpt_name) == (("early",), ("head",), "multi.ckpt")
    assert (config.network, config.head) == ("squeezenet", "regression")  # the checkpoint's, not the default
    explicit = finetune.parse_config(["--init", str(pretrained), "--network", "cbam-aspp-squeezenet",
                                      "--freeze", "none", "--reinit", "head", ".*/bn"])
    assert explicit.network == "cbam-aspp-squeezenet" and explicit.freeze == ("none",)
    assert explicit.reinit == ("head", ".*/bn")
    scratch = finetune.parse_config(["--init", "none"])
    assert scratch.init is None and scratch.network == TrainConfig.network
    assert (scratch.freeze, scratch.reinit) == ((), ())  # from scratch everything trains
    with pytest.raises(SystemExit):
        finetune.parse_config(["--init", str(pretrained) + "-missing"])


def test_finetune_command_writes_checkpoint_curves_and_prediction_figure(command_run, pretrained):
    out, (result, metrics) = command_run
    assert result.ckpt_dir == out.absolute() / "multi.ckpt" and result.curves.is_file()
    assert (out / "multi.logs" / "predictions.png").stat().st_size > 10_000
    assert (out / "multi.logs" / "split.json").is_file()
    assert metrics["network"] == "squeezenet" and metrics["split"] == "val"
    # what it reports is the final checkpoint's score: the training's own validation of that state
    row = json.loads((out / "multi.logs" / "metrics.jsonl").read_text().splitlines()[-1])
    written = json.loads((out / "multi.logs" / "final_metrics.json").read_text())
    for key in ("val_loss", "val_accuracy", "val_object_accuracy", "val_scene_accuracy", "val_objects"):
        assert metrics[key] == pytest.approx(row[key], rel=1e-5) and written[key] == metrics[key], key
    stored = CheckpointStore(result.ckpt_dir, read_only=True).read_json("config")
    assert stored["freeze"] == list(FINETUNE["freeze"]) and stored["reinit"] == ["head"]  # the default reinit
    # its one epoch ran frozen (--unfreeze-after 1): the frozen leaves are the --init's bit for bit, fire9
    # trained from the --init's values, the head re-initialised (not the --init's) and trained
    init, final = _flat(read_checkpoint(pretrained).variables), _flat(read_checkpoint(result.ckpt_dir).variables)
    assert set(final) == set(init)
    for path, value in final.items():
        module = path.split("/")[1]
        if module in BACKBONE - {"fire9"}:
            assert value.tobytes() == init[path].tobytes(), path
        else:
            assert not np.array_equal(value, init[path]), path
    fresh = _flat(models.init_variables(models.build("squeezenet"), jax.random.key(TrainConfig.seed)))
    for path in [p for p in final if p.split("/")[1] not in BACKBONE]:
        assert not np.array_equal(final[path], fresh[path]), f"{path} did not train"


def test_param_tree_notebook_runs_top_to_bottom(command_run, pretrained, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    out, (result, _) = command_run
    monkeypatch.setenv("JAXGRASP_PRETRAINED", str(pretrained))
    monkeypatch.setenv("JAXGRASP_FINETUNED", str(result.ckpt_dir))
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    nb = nbformat.read(REPO / "notebooks" / "param_tree.ipynb", as_version=4)
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(REPO)}}).execute()
    text = "\n".join(o.get("text", "") + "".join(o.get("data", {}).get("text/plain", ""))
                     for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "params/fire2/squeeze/conv/kernel" in text and "frozen" in text and "trainable" in text
    assert "total" in text  # param_table
    assert "params/fire2" in text and "unchanged" in text  # the per-subtree change: the frozen backbone


def test_param_tree_notebook_helpers():
    """The notebook's own tables (its helpers cell, run here on random trees)."""
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(REPO / "notebooks" / "param_tree.ipynb", as_version=4)
    scope: dict = {}
    exec(next(c.source for c in nb.cells if "def leaf_rows" in c.source), scope)
    leaf_rows, rows_text, relative_change = scope["leaf_rows"], scope["rows_text"], scope["relative_change"]
    model = models.build("squeezenet")
    before, after = (jax.device_get(models.random_variables(model, 1)) for _ in range(2))
    after["params"]["conv10"]["kernel"] = after["params"]["conv10"]["kernel"] * 2.0
    rows = leaf_rows(before, "backbone")
    assert sum(r.count for r in rows if r.path.startswith("params/")) == 209_176
    assert {r.status for r in rows if r.path.startswith("params/stem")} == {"frozen"}
    assert "trainable: " in rows_text(rows)
    change = {c["subtree"]: c for c in relative_change(before, after)}
    assert change["params/stem"]["unchanged"] and change["params/stem"]["relative_change"] == 0.0
    assert not change["params/conv10"]["unchanged"] and 0 < change["params/conv10"]["relative_change"] < 1


def test_object_metrics_attribute_each_grasp_to_the_nearest_object():
    from jaxgrasp.grasp import Grasp
    from jaxgrasp.training.evaluate import object_metrics, score_objects

    # object 7 at (20, 20), object 3 at (60, 60) (ids need not be 0..n-1), one unlabelled rectangle (-1)
    truths = np.stack([Grasp(20, 20, 0.0, 20, 10).to_rectangle(), Grasp(21, 20, 0.1, 20, 10).to_rectangle(),
                       Grasp(60, 60, 0.0, 20, 10).to_rectangle(), Grasp(90, 20, 0.0, 20, 10).to_rectangle()])
    ids = np.array([7, 7, 3, -1])
    grasps = [Grasp(20, 20, 0.0, 20, 10, 0.9),    # on object 7, correct
              Grasp(58, 60, 1.2, 20, 10, 0.8),    # nearest object 3, wrong angle: object 3's top-1 grasp
              Grasp(61, 60, 0.0, 20, 10, 0.7)]    # also object 3's, correct, ranked below
    scored = score_objects(grasps, truths, ids)
    assert scored["ids"] == [3, 7] and scored["assigned"] == [1, 0, 0]
    assert scored["top1"] == [False, True] and scored["topk"] == [True, True]
    second = score_objects(grasps[:1], truths, ids)  # object 3 gets no grasp: a failure at top-1 and top-k
    assert second["top1"] == [False, True] and second["topk"] == [False, True]
    metrics = object_metrics([{"objects": scored}, {"objects": second}, {}], top_k=3)
    assert metrics == {"val_object_accuracy": 0.5, "val_object_top3_accuracy": 0.75, "val_scene_accuracy": 0.0,
                       "val_scene_top3_accuracy": 0.5, "val_objects": 4}
    assert object_metrics([{}], top_k=3) == {}
