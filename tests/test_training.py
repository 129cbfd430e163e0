"""The training loop on tiny synthetic runs: learning, determinism, resume, data parallelism, failure paths."""

import dataclasses
import json
import os
import pathlib
import re
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from jaxgrasp.checkpoint import CheckpointStore
from jaxgrasp.data.synthetic import generate_dataset
from jaxgrasp.training import loop
from jaxgrasp.training.config import TrainConfig

REPO = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def synthetic_root(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("synthetic")
    generate_dataset(root, 16, seed=5)
    return root


def _config(root, tmp_path, **overrides) -> TrainConfig:
    base = dict(dataset="cornell", dataset_path=str(root), network="squeezenet", head="regression", input_size=64,
                crop_size=200, batch_size=4, epochs=2, batches_per_epoch=3, val_batches=1, lr=3e-3,
                lr_schedule="cosine", warmup_steps=1, outdir=str(tmp_path / "out"), progress=False, seed=1)
    base.update(overrides)
    return TrainConfig(**base)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(tree))]


def _quiet(*_args, **_kw):
    pass


RUN = dict(epochs=3, batches_per_epoch=3, lr_schedule="constant")


@pytest.fixture(scope="module")
def full_run(synthetic_root, tmp_path_factory):
    """One uninterrupted tiny run that several tests compare against."""
    return loop.fit(_config(synthetic_root, tmp_path_factory.mktemp("full"), **RUN), say=_quiet)


def test_a_few_steps_lower_the_loss(full_run):
    rows = [json.loads(line) for line in (full_run.log_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    assert rows[-1]["train_loss"] < 0.5 * rows[0]["train_loss"]
    assert full_run.curves.is_file() and full_run.curves.stat().st_size > 1000
    assert (full_run.log_dir / "split.json").is_file()
    assert list((full_run.log_dir / "tensorboard").iterdir())
    assert {k: rows[-1][k] for k in full_run.metrics if k in rows[-1]} == {  # the run reports its last row
        k: v for k, v in full_run.metrics.items() if k in rows[-1]} and "val_accuracy" in rows[-1]


def test_checkpoints_record_the_input_spec(full_run):
    from jaxgrasp.checkpoint import read_checkpoint
    from jaxgrasp.frames import InputSpec, checkpoint_input_spec

    checkpoint = read_checkpoint(full_run.ckpt_dir, variables=False)
    assert checkpoint.input == InputSpec(("depth",), 64, 200, "centre").to_dict() and checkpoint.variables is None
    assert checkpoint_input_spec(checkpoint.input, checkpoint.config)[1] == "checkpoint input spec"


def test_same_seed_same_parameters(synthetic_root, tmp_path, full_run):
    again = loop.fit(_config(synthetic_root, tmp_path, **RUN), say=_quiet)
    for x, y in zip(_leaves(full_run.state.variables), _leaves(again.state.variables)):
        np.testing.assert_array_equal(x, y)


def test_a_fresh_run_sets_an_earlier_one_aside(synthetic_root, tmp_path):
    config = _config(synthetic_root, tmp_path, epochs=1, batches_per_epoch=2, lr_schedule="constant")
    loop.fit(config, say=_quiet)
    messages = []
    loop.fit(dataclasses.replace(config, seed=2), say=messages.append)
    (old_ckpt,) = tmp_path.glob("out/*.ckpt.old-*")
    (old_logs,) = tmp_path.glob("out/*.logs.old-*")
    assert any("held an earlier run" in m and str(old_ckpt) in m for m in messages)
    assert CheckpointStore(old_ckpt, read_only=True).read_json("config")["seed"] == 1
    assert CheckpointStore(config.ckpt_dir, read_only=True).read_json("config")["seed"] == 2
    assert len((old_logs / "metrics.jsonl").read_text().splitlines()) == 1


def test_interrupted_then_resumed_equals_uninterrupted(synthetic_root, tmp_path, full_run):
    def interrupt_after_first_epoch(message):
        if message.startswith("epoch 1/"):
            raise KeyboardInterrupt

    interrupted = _config(synthetic_root, tmp_path, **RUN)
    with pytest.raises(KeyboardInterrupt):
        loop.fit(interrupted, say=interrupt_after_first_epoch)
    assert CheckpointStore(interrupted.ckpt_dir, read_only=True).latest_step() == 3
    resumed = loop.fit(dataclasses.replace(interrupted, resume=True), say=_quiet)
    assert int(resumed.state.step) == int(full_run.state.step) == 9
    for x, y in zip(_leaves(full_run.state.variables), _leaves(resumed.state.variables)):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(_leaves(full_run.state.opt_state), _leaves(resumed.state.opt_state)):
        np.testing.assert_array_equal(x, y)
    rows = [json.loads(line) for line in (resumed.log_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3]


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(synthetic_root, tmp_path, monkeypatch):
    real = loop.make_train_step

    def poisoned(*args, **kw):
        step = real(*args, **kw)

        def wrapped(state, batch):
            new_state, metrics = step(state, batch)
            if int(new_state.step) >= 5:
                metrics = {**metrics, "loss": np.float32("nan")}
            return new_state, metrics
        return wrapped

    monkeypatch.setattr(loop, "make_train_step", poisoned)
    config = _config(synthetic_root, tmp_path, **RUN)
    with pytest.raises(loop.NonFiniteLossError, match=r"loss is nan at step 5 .*checkpoint 3"):
        loop.fit(config, say=_quiet)
    store = CheckpointStore(config.ckpt_dir, read_only=True)
    assert store.latest_step() == 3
    assert store.read_json("network")["name"] == "squeezenet"


def test_bad_samples_are_skipped_and_too_many_stop_the_run(synthetic_root, tmp_path, caplog):
    import shutil

    root = tmp_path / "data"
    shutil.copytree(synthetic_root, root)
    depth_files = sorted(root.rglob("pcd*d.tiff"))
    depth_files[0].write_bytes(b"not a tiff")
    result = loop.fit(_config(root, tmp_path, **{**RUN, "epochs": 1}, split=0.75, max_bad_fraction=0.2), say=_quiet)
    assert int(result.state.step) == 3
    assert any(depth_files[0].name in r.getMessage() for r in caplog.records)
    for f in depth_files[1:8]:
        f.write_bytes(b"")
    from jaxgrasp.data.pipeline import TooManyBadSamplesError

    with pytest.raises(TooManyBadSamplesError, match=r"pcd\d+d\.tiff"):
        loop.fit(_config(root, tmp_path / "again", **{**RUN, "epochs": 1}, split=0.75, max_bad_fraction=0.2),
                 say=_quiet)


MULTI_DEVICE_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    from jaxgrasp import models
    from jaxgrasp.data import open_dataset
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import make_loader
    from jaxgrasp.training.config import TrainConfig
    from jaxgrasp.training.state import create_state, make_mesh
    from jaxgrasp.training.step import make_train_step, put_batch, put_replicated

    assert len(jax.devices()) == 4, jax.devices()
    # Random-angle rotation resamples the depth bilinearly: the generator's 1 mm depth steps would otherwise leave
    # exact ties inside max-pool windows, where either choice is a valid gradient and the sharded program may
    # route it to another element than the single-device one (a 1% gradient difference, not float noise).
    config = TrainConfig(dataset="cornell", dataset_path=sys.argv[1], input_size=64, crop_size=200, batch_size=8,
                         network="cbam-aspp-squeezenet", rotate="random")  # BN everywhere, ASPP's pool too
    reader = open_dataset("cornell", sys.argv[1], use_rgb=False)
    batch = next(iter(make_loader(reader, None, PipelineConfig.from_train(config), train=True)))
    model = models.build(config.network)
    variables = jax.device_get(models.random_variables(model, 0))  # host copy (steps donate); nothing to compile
    if sys.argv[2] == "float64":  # the same step in float64 (JAX_ENABLE_X64): rounding can no longer hide a gap
        wide = lambda a: np.asarray(a, np.float64) if np.asarray(a).dtype == np.float32 else a
        variables, batch = jax.tree.map(wide, variables), {k: wide(v) for k, v in batch.items()}
    # SGD, not Adam: conv biases before BatchNorm have a true gradient of zero, and Adam scales the float
    # noise there up to +-lr, which would hide a real difference between the two steps or fake one.
    import optax
    tx = optax.sgd(0.05)
    out = {}
    for n in (1, 4):
        mesh = make_mesh(n)
        state = put_replicated(create_state(variables, tx, 0), mesh)
        step = make_train_step(model, tx, mesh)
        state, metrics = step(state, put_batch(batch, mesh))
        out[n] = (float(metrics["loss"]), [np.asarray(x) for x in jax.tree_util.tree_leaves(state.variables)])
    init = [np.asarray(x) for x in jax.tree_util.tree_leaves(variables)]
    d1 = [a - b for a, b in zip(out[1][1], init)]
    d4 = [a - b for a, b in zip(out[4][1], init)]
    gap = np.sqrt(sum(float(np.sum((a - b) ** 2)) for a, b in zip(d1, d4)))
    size = np.sqrt(sum(float(np.sum(a ** 2)) for a in d1))
    print(json.dumps({"loss1": out[1][0], "loss4": out[4][0], "relative_update_gap": gap / size,
                      "update_norm": size}))
""")


def test_four_device_step_equals_single_device(synthetic_root):
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "JAX_ENABLE_X64": "1"}
    proc = subprocess.run([sys.executable, "-c", MULTI_DEVICE_SCRIPT, str(synthetic_root), "float64"], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["loss1"] == pytest.approx(result["loss4"], rel=1e-5)
    assert result["update_norm"] > 1e-2  # the step did move the parameters (and the batch statistics)
    # In float64, so that rounding cannot hide a gap: measured 2e-14. A real difference (a per-device
    # statistic, a gradient routed elsewhere) shows far above that; float32 rounding alone gives 1.7e-3 here
    # (the script's "float32" argument), too loose to tell the two apart.
    assert result["relative_update_gap"] < 1e-10


def test_evaluate_command_scores_a_checkpoint_and_draws_it(full_run, tmp_path, capsys):
    from train import evaluate as evaluate_cmd

    out = tmp_path / "eval.json"
    metrics = evaluate_cmd.main(["--ckpt", str(full_run.ckpt_dir), "--step", "latest", "--figure",
                                 str(tmp_path / "eval.png"), "--figure-samples", "2", "--json", str(out)])
    printed = capsys.readouterr().out
    val_names = json.loads((full_run.log_dir / "split.json").read_text())["splits"]["val"]
    assert metrics["samples"] == len(val_names) and metrics["split"] == "val"  # the run's own split, rebuilt
    # the same numbers as the run's own validation of that checkpoint (loss: a continuous check, not a 0 == 0)
    rows = [json.loads(line) for line in (full_run.log_dir / "metrics.jsonl").read_text().splitlines()]
    for key in ("val_accuracy", "val_top5_accuracy", "val_loss"):
        assert metrics[key] == pytest.approx(rows[-1][key], rel=1e-5), key
    assert metrics["val_accuracy"] == pytest.approx(np.mean(metrics["per_image_top1"]))
    assert len(metrics["per_image_top1"]) == metrics["val_images"] == len(val_names)
    stored = json.loads(out.read_text())  # what --json wrote and the summary line printed are those numbers
    assert {k: stored[k] for k in ("val_accuracy", "val_loss", "network")} == {
        k: metrics[k] for k in ("val_accuracy", "val_loss", "network")} and stored["network"] == "squeezenet"
    assert (f"top-1 accuracy {metrics['val_accuracy']:.3f}, top-5 {metrics['val_top5_accuracy']:.3f}, "
            f"loss {metrics['val_loss']:.4f}") in printed
    assert (tmp_path / "eval.png").stat().st_size > 10_000
    # --step picks the checkpoint: the first epoch's step scores what the first epoch's validation did
    first = evaluate_cmd.main(["--ckpt", str(full_run.ckpt_dir), "--step", "3", "--figure",
                               str(tmp_path / "eval3.png"), "--figure-samples", "1"])
    assert first["val_loss"] == pytest.approx(rows[0]["val_loss"], rel=1e-5)
    assert first["val_loss"] != pytest.approx(metrics["val_loss"], rel=1e-3)


def test_restoring_into_another_network_names_the_parameter(full_run):
    from jaxgrasp import models
    from jaxgrasp.checkpoint import CheckpointError

    store = CheckpointStore(full_run.ckpt_dir, read_only=True)
    other = models.abstract_variables(models.build("cbam-squeezenet"))
    with pytest.raises(CheckpointError, match=r"params/cbam1/"):
        store.restore_variables(other)


# ------------------------------------------------------------------ GG-CNN / GR-ConvNet command lines

# Their flags as they type them (train_ggcnn.py / train_network.py), then ours that keep the run tiny and
# equal to `_config(**RUN)` so that the persistent XLA cache serves its compiled steps.
GGCNN_TRAIN = ("--dataset cornell --dataset-path {root} --use-depth 1 --use-rgb 0 --split 0.9 --ds-rotate 0.0 "
               "--num-workers 0 --batch-size 4 --epochs 1 --batches-per-epoch 2 --val-batches 1 --input-size 64 "
               "--outdir {out} --logdir {out}/logs")
OURS_TINY = "--network squeezenet --head regression --crop-size 200 --lr-schedule constant --seed 1 --no-progress"


def test_a_ggcnn_style_training_command_runs_unchanged(synthetic_root, tmp_path, capsys):
    from train import pretrain

    argv = (GGCNN_TRAIN.format(root=synthetic_root, out=tmp_path) + " " + OURS_TINY).split()
    result = pretrain.main(argv)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-4].startswith("done in") and lines[-3] == f"checkpoint: {tmp_path.absolute() / 'cornell.ckpt'}"
    stored = CheckpointStore(result.ckpt_dir, read_only=True).read_json("config")
    assert (stored["use_depth"], stored["use_rgb"], stored["split"], stored["input_size"]) == (True, False, 0.9, 64)
    assert result.log_dir == tmp_path.absolute() / "logs" and (tmp_path / "logs" / "metrics.jsonl").is_file()


def test_a_ggcnn_style_evaluate_command_writes_the_jacquard_output(full_run, synthetic_root, tmp_path, capsys,
                                                                  monkeypatch):
    import functools

    from jaxgrasp.data.jacquard import read_jacquard_grasps
    from jaxgrasp.training import evaluate as evaluate_module
    from train import evaluate as evaluate_cmd

    # The tiny run's quality stays under the decoder's 0.2 threshold (even under 0): take every peak.
    every_peak = functools.partial(evaluate_module.decode_maps, threshold=-1e9)
    monkeypatch.setattr(evaluate_module, "decode_maps", every_peak)

    out = tmp_path / "jacquard.txt"
    argv = (f"--network {full_run.ckpt_dir} --dataset cornell --dataset-path {synthetic_root} --use-depth 1 "
            f"--use-rgb 0 --split 0.5 --ds-rotate 0.0 --num-workers 0 --n-grasps 3 --iou-threshold 0.2 --iou-eval "
            f"--jacquard-output {out} --vis --step latest --figure {tmp_path / 'eval.png'} --figure-samples 1").split()
    metrics = evaluate_cmd.main(argv)
    text = capsys.readouterr().out
    assert metrics["samples"] == 8 and metrics["split"] == "val" and metrics["iou_threshold"] == 0.2
    correct, total, rate = re.search(r"IOU Results: (\d+)/(\d+) = ([0-9.]+) \(top-3", text).groups()
    assert int(total) == metrics["val_images"] and int(correct) / int(total) == pytest.approx(float(rate))
    assert float(rate) == pytest.approx(metrics["val_top3_accuracy"], abs=1e-6)
    assert f"Jacquard output saved to {out}" in text and "--vis:" in text
    lines = out.read_text().splitlines()
    assert len(lines) >= 2 and len(lines) % 2 == 0  # a name line, then its best grasp
    names = {p.name[: -len("cpos.txt")] for p in synthetic_root.rglob("*cpos.txt")}
    for name, grasp in zip(lines[::2], lines[1::2]):
        assert name in names and len(grasp.split(";")) == 5
    out.write_text(grasp + "\n")  # the grasp line is a Jacquard grasp line (the frame mapping: test_field_habits.py)
    assert len(read_jacquard_grasps(out)) == 1
