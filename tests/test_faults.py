"""The fault suite (issue 18): preemption and kill -9 followed by --resume, damaged steps, a full disk, runs that
must not start, and one clear line for every bad input of the train.* commands.

Everything trains the one tiny run of `ARGV` (squeezenet, 64 px, 3 epochs of 3 batches): once uninterrupted
(the module's `reference`), then interrupted at a named moment (`jaxgrasp.training.preemption.fault_point`)
and resumed, each compared bit for bit with it. Processes are started only where a real process is the
point (SIGKILL, the exit code of SIGTERM); SIGTERM itself is sent to this process, whose handler the run
installs, so the compiled steps are shared.
"""

import argparse
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys

import jax
import numpy as np
import pytest
from needs import absent

from jaxgrasp.checkpoint import CheckpointStore, read_checkpoint
from jaxgrasp.data.synthetic import generate_dataset
from jaxgrasp.errors import Preempted, run_main
from jaxgrasp.training import loop, preemption
from jaxgrasp.training.config import add_flags, from_args

REPO = pathlib.Path(__file__).resolve().parents[1]
ARGV = ("--dataset cornell --network squeezenet --head regression --input-size 64 --crop-size 200 --batch-size 4 "
        "--epochs 3 --batches-per-epoch 3 --val-batches 1 --lr 3e-3 --lr-schedule constant --seed 1 "
        "--no-progress").split()
TIMING = ("epoch_seconds", "val_images_per_s")  # the only row entries that may differ between runs


def _quiet(*_args, **_kw):
    pass


@pytest.fixture(scope="module")
def data_root(tmp_path_factory) -> pathlib.Path:
    root = tmp_path_factory.mktemp("faults-data")
    generate_dataset(root, 16, seed=5)
    return root


def _argv(root, out, *extra) -> list[str]:
    return [*ARGV, "--dataset-path", str(root), "--outdir", str(out), *extra]


def _config(root, out, *extra):
    parser = argparse.ArgumentParser()
    add_flags(parser)
    return from_args(parser.parse_args(_argv(root, out, *extra)))


def _rows(log_dir) -> list[dict]:
    rows = [json.loads(line) for line in (pathlib.Path(log_dir) / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(tree))]


@pytest.fixture(scope="module")
def reference(data_root, tmp_path_factory):
    """The uninterrupted run: its final variables and optimiser state, and its metrics rows."""
    out = tmp_path_factory.mktemp("reference")
    result = loop.fit(_config(data_root, out), say=_quiet)
    return {"variables": _leaves(result.state.variables), "opt_state": _leaves(result.state.opt_state),
            "rows": _rows(result.log_dir), "ckpt_dir": result.ckpt_dir, "log_dir": result.log_dir}


def _assert_equals_reference(result, reference):
    assert int(result.state.step) == 9
    for x, y in zip(reference["variables"], _leaves(result.state.variables), strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(reference["opt_state"], _leaves(result.state.opt_state), strict=True):
        np.testing.assert_array_equal(x, y)
    assert _rows(result.log_dir) == reference["rows"]  # exactly one row per epoch, the same values


@pytest.fixture
def fault(monkeypatch):
    """Arm `preemption.fault_point` in this process: fault('step:5:SIGTERM')."""
    def arm(spec: str):
        monkeypatch.setenv(preemption.FAULT_ENV, spec)
        monkeypatch.setattr(preemption, "_counts", {})
    yield arm
    monkeypatch.delenv(preemption.FAULT_ENV, raising=False)


# ------------------------------------------------------------------------------------------- preemption

# (fault point, count, the step of the checkpoint written, the batches of its epoch already trained)
SIGTERM_POINTS = {
    "during a step": ("step:5", 5, 2),  # epoch 2, second batch: a mid-epoch checkpoint
    "during a save": ("save:1", 3, 0),  # the signal arrives while epoch 1's checkpoint is written
    "between epochs": ("epoch:3", 6, 0),  # the start of epoch 3
}


@pytest.mark.parametrize("point", SIGTERM_POINTS)
def test_sigterm_writes_a_checkpoint_and_resume_is_bit_exact(point, data_root, tmp_path, reference, fault):
    spec, step, batches = SIGTERM_POINTS[point]
    config = _config(data_root, tmp_path)
    fault(f"{spec}:SIGTERM")
    with pytest.raises(Preempted, match=rf"SIGTERM: .*checkpoint {step} .*--resume") as stopped:
        loop.fit(config, say=_quiet)
    assert stopped.value.exit_code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is the run's only
    with CheckpointStore(config.ckpt_dir, read_only=True) as store:
        assert store.latest_step() == step
        assert store.read_json("data").get("epoch_batches", 0) == batches
    fault("")
    _assert_equals_reference(loop.fit(_config(data_root, tmp_path, "--resume"), say=_quiet), reference)


def _command(args, env_extra) -> subprocess.CompletedProcess:
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1", "JAXGRASP_NO_TUNING": "1",
           "JAX_PLATFORMS": "cpu", **env_extra}  # with the session's XLA cache (conftest)
    return subprocess.run([sys.executable, "-m", "train.pretrain", *args], env=env, cwd=REPO, capture_output=True,
                          text=True, timeout=600)


# (fault, expected exit status, the latest checkpoint left: the steps it may be). Epochs end at steps 3, 6, 9.
KILLS = {
    "SIGKILL during a step": ("step:5:SIGKILL", -signal.SIGKILL, (3,)),
    # the 2nd save is step 6's, written asynchronously: the kill lands while it is written (its row is in the
    # log, the step is not: 3 is the latest) or just after it finished (6); never a damaged 6
    "SIGKILL during a save": ("save:2:SIGKILL", -signal.SIGKILL, (3, 6)),
    "SIGTERM to the command": ("step:4:SIGTERM", 128 + signal.SIGTERM, (4,)),
}


@pytest.mark.parametrize("case", KILLS)
def test_a_killed_command_resumes_bit_exact(case, data_root, tmp_path, reference):
    spec, status, steps = KILLS[case]
    proc = _command(_argv(data_root, tmp_path), {preemption.FAULT_ENV: spec})
    assert proc.returncode == status, proc.stderr[-3000:]
    if status > 0:  # preempted: one line saying where the checkpoint is and how to go on
        assert "Traceback" not in proc.stderr
        assert f"SIGTERM: stopped at a step boundary; checkpoint {steps[0]} (epoch 2, batch 1 of 3)" in proc.stderr
        assert "--resume" in proc.stderr
    with CheckpointStore(tmp_path / "cornell.ckpt", read_only=True) as store:
        assert store.latest_step() in steps and store.newest_readable_step() == store.latest_step()
    from train import pretrain

    _assert_equals_reference(pretrain.main(_argv(data_root, tmp_path, "--resume")), reference)


def test_resume_with_nothing_to_resume_says_so(data_root, tmp_path, capsys):
    from train import pretrain

    with pytest.raises(SystemExit) as stopped:
        run_main(pretrain.main, _argv(data_root, tmp_path, "--resume"))
    assert stopped.value.code == 2
    err = capsys.readouterr().err
    assert "holds no checkpoint to continue from" in err and "--resume-or-start" in err
    assert not (tmp_path / "cornell.ckpt").exists() or not any((tmp_path / "cornell.ckpt").iterdir())
    result = loop.fit(_config(data_root, tmp_path, "--resume-or-start", "--epochs", "1", "--batches-per-epoch",
                              "1"), say=_quiet)
    assert int(result.state.step) == 1


# ------------------------------------------------------------------------------------------ damaged steps

def _damage(step_dir: pathlib.Path, how: str) -> None:
    arrays = sorted((f for f in (step_dir / "variables").rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    if how == "truncated array file":
        biggest = arrays[-1]
        biggest.write_bytes(biggest.read_bytes()[: biggest.stat().st_size // 2])
    elif how == "deleted array file":
        arrays[-1].unlink()
    elif how == "_METADATA gone":
        (step_dir / "variables" / "_METADATA").unlink()


DAMAGE = ("truncated array file", "deleted array file", "_METADATA gone")


@pytest.mark.parametrize("how", DAMAGE)
def test_readers_fall_back_to_the_newest_readable_step(how, reference, tmp_path, capsys):
    ckpt = tmp_path / "run.ckpt"
    shutil.copytree(reference["ckpt_dir"], ckpt)
    _damage(ckpt / "9", how)
    lines = []
    checkpoint = read_checkpoint(ckpt, "latest", say=lines.append)
    assert checkpoint.step == 6 and checkpoint.variables is not None
    assert len(lines) == 1 and f"{ckpt}/9" in lines[0] and "damaged" in lines[0] and "step 6" in lines[0]
    from train import evaluate as evaluate_cmd

    capsys.readouterr()
    evaluate_cmd.main(["--ckpt", str(ckpt), "--step", "latest"])
    damaged = [line for line in capsys.readouterr().err.splitlines() if "damaged" in line]
    assert len(damaged) == 1 and f"{ckpt}/9 is damaged" in damaged[0] and "reading step 6 instead" in damaged[0]


def test_resume_after_a_damaged_step_continues_from_the_earlier_one(reference, data_root, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    shutil.copytree(reference["ckpt_dir"], out / "cornell.ckpt")
    shutil.copytree(reference["log_dir"], out / "cornell.logs")
    _damage(out / "cornell.ckpt" / "9", "truncated array file")
    lines = []
    result = loop.fit(_config(data_root, out, "--resume"), say=lines.append)
    assert any("cornell.ckpt/9 is damaged" in line and "moved it to" in line for line in lines)
    _assert_equals_reference(result, reference)


# ------------------------------------------------------------------------------------------- a full disk

@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "disk"
    mount.mkdir()
    if os.geteuid() != 0 or not shutil.which("mount"):
        absent("the full-disk case mounts a small tmpfs, which needs root and mount(8)")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mount)], capture_output=True)
    if proc.returncode:
        absent(f"the full-disk case: mounting a tmpfs is not permitted here: {proc.stderr.decode().strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_a_full_disk_is_one_line_and_keeps_the_earlier_step(small_disk):
    from jaxgrasp.checkpoint import CheckpointError

    network = {"name": "squeezenet", "options": {}}
    small = {"params": {"w": np.ones((256, 256), np.float32)}, "batch_stats": {}}  # 256 KiB
    noise = np.random.default_rng(0).random((1024, 4096), dtype=np.float32)  # 16 MiB that do not compress
    big = {"params": {"w": noise}, "batch_stats": {}}
    store = CheckpointStore(small_disk / "run.ckpt")
    store.save(1, variables=small, network=network)
    store.wait()
    with pytest.raises(CheckpointError) as full:
        store.save(2, variables=big, network=network)
        store.wait()
    message = str(full.value)
    assert str(small_disk / "run.ckpt") in message and "16.0 MiB" in message and "\n" not in message
    assert not [p for p in (small_disk / "run.ckpt").iterdir() if "tmp" in p.name]
    with CheckpointStore(small_disk / "run.ckpt", read_only=True) as again:
        assert again.newest_readable_step() == 1
        np.testing.assert_array_equal(again.restore_variables(small, 1)["params"]["w"], small["params"]["w"])


# ---------------------------------------------------------------------------- nothing moved before it starts

def test_a_run_refused_at_start_leaves_the_earlier_run_in_place(data_root, tmp_path):
    config = _config(data_root, tmp_path, "--epochs", "1", "--batches-per-epoch", "1")
    loop.fit(config, say=_quiet)
    refusals = {("--input-size", "7"): "--input-size must be at least 8",
                ("--crop-size", "1000"): "--crop-size 1000 is larger than the frames of --dataset cornell",
                ("--freeze", "nosuchlayer"): "--freeze 'nosuchlayer' matches none of the network's",
                ("--init", str(tmp_path / "nothing.ckpt")): "nothing.ckpt: no such checkpoint directory"}
    for bad, expected in refusals.items():
        with pytest.raises(ValueError, match=re.escape(expected)):
            loop.fit(_config(data_root, tmp_path, "--epochs", "1", "--batches-per-epoch", "1", *bad), say=_quiet)
        assert not list(tmp_path.glob("*.old-*")), bad
    assert CheckpointStore(config.ckpt_dir, read_only=True).latest_step() == 1


def test_an_init_inside_the_run_folder_is_read_before_it_is_moved(data_root, tmp_path):
    first = _config(data_root, tmp_path, "--epochs", "1", "--batches-per-epoch", "1")
    loop.fit(first, say=_quiet)
    lines = []
    again = loop.fit(_config(data_root, tmp_path, "--epochs", "1", "--batches-per-epoch", "1", "--init",
                             str(first.ckpt_dir)), say=lines.append)
    assert any(line.startswith("loaded ") for line in lines) and int(again.state.step) == 1
    (old,) = tmp_path.glob("cornell.ckpt.old-*")
    assert CheckpointStore(old, read_only=True).latest_step() == 1


# ------------------------------------------------------------------------------------- validation faults

def test_a_bad_validation_sample_is_skipped_counted_once_and_a_failure_saves_first(data_root, tmp_path):
    root = tmp_path / "data"
    shutil.copytree(data_root, root)
    config = _config(root, tmp_path / "a", "--epochs", "1", "--val-batches", "10", "--max-bad-fraction", "0.5")
    from jaxgrasp.training.data import dataset_and_split

    reader, sp = dataset_and_split(config, say=_quiet)
    val = sp.indices(reader, "val")
    pathlib.Path(reader.paths(int(val[0]))["depth"]).write_bytes(b"not a tiff")
    result = loop.fit(config, say=_quiet)
    assert result.metrics["val_bad_samples"] == 1 and result.metrics["val_images"] == len(val) - 1
    strict = _config(root, tmp_path / "b", "--epochs", "1", "--val-batches", "10", "--max-bad-fraction", "0")
    from jaxgrasp.data.pipeline import TooManyBadSamplesError

    with pytest.raises(TooManyBadSamplesError, match=r"^1 of \d+ samples failed to load, more than "
                                                     r"max_bad_fraction=0(\.0)? allows"):
        loop.fit(strict, say=_quiet)
    with CheckpointStore(strict.ckpt_dir, read_only=True) as store:  # the epoch's training was saved first
        assert store.latest_step() == 3 and store.read_json("data")["epoch_batches"] == 3
    resumed = loop.fit(_config(root, tmp_path / "b", "--epochs", "1", "--val-batches", "10", "--max-bad-fraction",
                               "0.5", "--resume"), say=_quiet)  # validates the saved training, trains nothing
    assert int(resumed.state.step) == 3 and [r["epoch"] for r in _rows(resumed.log_dir)] == [1]


def test_padded_rows_count_in_neither_loss_nor_accuracy(reference, data_root):
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    whole = evaluate_checkpoint(reference["ckpt_dir"], step="latest", split="val", batch_size=4, progress=False)
    padded = evaluate_checkpoint(reference["ckpt_dir"], step="latest", split="val", batch_size=3, progress=False)
    assert whole["val_images"] == padded["val_images"]
    assert padded["val_loss"] == pytest.approx(whole["val_loss"], rel=1e-5)
    assert padded["val_accuracy"] == whole["val_accuracy"]


# ----------------------------------------------------------------------------------- transfer decisions

def _squeezenet_variables():
    from jaxgrasp import models

    return jax.device_get(models.random_variables(models.build("squeezenet"), 0))


def test_a_reinitialised_leaf_trains_although_its_preset_is_frozen():
    from types import SimpleNamespace

    from jaxgrasp import transfer

    variables = _squeezenet_variables()
    config = SimpleNamespace(freeze=("early",), reinit=("stem",), unfreeze_after=None, batches_per_epoch=1)
    plan = transfer.plan(config, variables, variables)
    mask = transfer.trainable_mask(plan.labels)
    assert all(jax.tree_util.tree_leaves(mask["stem"]))
    assert not any(jax.tree_util.tree_leaves(mask["fire2"]))
    assert not any(m.startswith("stem") for m in plan.frozen_bn)
    assert any("re-initialised and therefore trained" in line for line in plan.summary())


@pytest.mark.parametrize("flag", ["freeze", "reinit"])
def test_a_pattern_that_matches_no_leaf_is_an_error(flag):
    from types import SimpleNamespace

    from jaxgrasp import transfer

    variables = _squeezenet_variables()
    values = {"freeze": (), "reinit": (), flag: ("nosuchlayer",)}
    config = SimpleNamespace(**values, unfreeze_after=None, batches_per_epoch=1)
    with pytest.raises(transfer.TransferError, match=rf"--{flag} 'nosuchlayer' matches none of the network's"):
        transfer.plan(config, variables, variables)


# ------------------------------------------------------------------------ one clear line per bad input

BAD_TRAIN_FLAGS = {
    "--lr -1": (["--lr", "-1"], "--lr must be > 0"),
    "--epochs 0": (["--epochs", "0"], "--epochs must be > 0"),
    "--batches-per-epoch 0": (["--batches-per-epoch", "0"], "--batches-per-epoch must be > 0"),
    "--batch-size 0": (["--batch-size", "0"], "--batch-size must be > 0"),
    "--input-size 7": (["--input-size", "7"], "--input-size must be at least 8"),
    "--crop-size 1000": (["--crop-size", "1000"], "--crop-size 1000 is larger than the frames"),
    "--freeze nosuchlayer": (["--freeze", "nosuchlayer"], "--freeze 'nosuchlayer' matches none"),
    "--reinit nosuchlayer": (["--init", "{ckpt}", "--reinit", "nosuchlayer"], "--reinit 'nosuchlayer' matches none"),
    "--init /nonexistent": (["--init", "/nonexistent"], "/nonexistent: no such checkpoint directory"),
    "cornell-crops with depth": (["--dataset", "cornell-crops"], "add --no-use-depth --use-rgb"),
}


@pytest.mark.parametrize("case", BAD_TRAIN_FLAGS)
def test_a_bad_training_flag_is_one_line_naming_it(case, data_root, tmp_path, reference, capsys):
    from train import pretrain

    extra, expected = BAD_TRAIN_FLAGS[case]
    extra = [e.format(ckpt=reference["ckpt_dir"]) for e in extra]
    with pytest.raises(SystemExit) as stopped:
        run_main(pretrain.main, _argv(data_root, tmp_path, *extra))
    err = capsys.readouterr().err
    assert stopped.value.code == 2, err
    assert expected in err and "Traceback" not in err and len(err.strip().splitlines()) <= 3, err
    assert not (tmp_path / "cornell.ckpt").exists()


def test_debug_shows_the_traceback(data_root, tmp_path, capsys):
    from train import pretrain

    with pytest.raises(SystemExit):
        run_main(pretrain.main, _argv(data_root, tmp_path, "--lr", "-1", "--debug"))
    assert "Traceback" in capsys.readouterr().err


def test_evaluate_errors_are_one_line(reference, tmp_path, capsys):
    from train import evaluate as evaluate_cmd

    cases = {"not a checkpoint": (["--ckpt", str(tmp_path)], "holds no finished checkpoint"),
             "--step abc": (["--ckpt", str(reference["ckpt_dir"]), "--step", "abc"], "--step must be best, latest")}
    for argv, expected in cases.values():
        with pytest.raises(SystemExit) as stopped:
            run_main(evaluate_cmd.main, argv)
        err = capsys.readouterr().err
        assert stopped.value.code == 2 and expected in err and "Traceback" not in err, err


def test_too_many_bad_samples_is_one_error_listing_them(data_root, tmp_path, capsys):
    from train import pretrain

    root = tmp_path / "data"
    shutil.copytree(data_root, root)
    for f in sorted(root.rglob("pcd*d.tiff"))[::3]:  # 6 of 16, never 8 in a row
        f.write_bytes(b"")
    with pytest.raises(SystemExit) as stopped:
        run_main(pretrain.main, _argv(root, tmp_path, "--max-bad-fraction", "0.2", "--split", "0.9", "--epochs",
                                      "1"))
    err = capsys.readouterr().err
    assert stopped.value.code == 2 and "Traceback (most recent call last)" not in err
    assert "samples failed to load, more than max_bad_fraction=0.2 allows" in err and "d.tiff" in err


def test_the_too_many_error_names_twenty_and_counts_the_rest():
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import GraspBatchIterator, TooManyBadSamplesError

    iterator = GraspBatchIterator.__new__(GraspBatchIterator)  # the counting alone, without a data set
    iterator._config, iterator._split_size, iterator._iterator = PipelineConfig(max_bad_fraction=0.5), 50, None
    iterator.failed = {}
    with pytest.raises(TooManyBadSamplesError) as too_many:
        for i in range(26):
            iterator._note_failure(i, f"/data/pcd{i:04d}cpos.txt: DataError: bad")
    lines = str(too_many.value).splitlines()
    assert lines[0].startswith("26 of 50 samples failed to load") and len(lines) == 22
    assert "pcd0019cpos.txt" in lines[20] and lines[21] == "  ... and 6 more"


def test_label_files_without_a_finite_rectangle_count_as_bad_samples(data_root, tmp_path, caplog):
    from jaxgrasp.data import open_dataset
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import TooManyBadSamplesError, make_loader

    root = tmp_path / "data"
    shutil.copytree(data_root, root)
    labels = sorted(root.rglob("*cpos.txt"))
    labels[0].write_text("")
    labels[1].write_text("nan nan\n" * 4)
    reader = open_dataset("cornell", root)
    config = PipelineConfig(input_size=64, crop_size=200, batch_size=4, max_bad_fraction=0.2)
    batches = iter(make_loader(reader, None, config, train=True))
    for _ in range(4):
        next(batches)
    assert len(batches.failed) == 2 and all("without grasps" in m for m in batches.failed.values())
    for f in labels[2:6]:
        f.write_text("")
    batches = iter(make_loader(open_dataset("cornell", root), None, config, train=True))
    with pytest.raises(TooManyBadSamplesError, match="without grasps"):
        for _ in range(8):
            next(batches)


def test_a_16_bit_depth_tiff_reads_with_a_depth_scale_and_a_negative_scale_says_the_sign(tmp_path):
    import cv2

    from jaxgrasp.frames import FrameError, check_depth, read_depth_file

    path = tmp_path / "depth.tiff"
    millimetres = np.full((48, 64), 650, np.uint16)
    assert cv2.imwrite(str(path), millimetres)
    depth = check_depth(read_depth_file(path), depth_scale=0.001)
    np.testing.assert_allclose(depth, 0.65, rtol=1e-6)
    with pytest.raises(FrameError, match="integer dtype uint16"):
        check_depth(read_depth_file(path))
    with pytest.raises(FrameError, match="the sign is wrong"):
        check_depth(read_depth_file(path), depth_scale=-0.001)
