"""The orbax wrapper: best-k plus latest, explicit-target restores, mismatch errors, atomic saves."""

import os
import pathlib
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.checkpoint import CheckpointError, CheckpointStore

NETWORK = {"name": "toy", "options": {"in_channels": 1}}


def _variables(scale: float = 1.0):
    return {
        "params": {"conv": {"kernel": jnp.full((3, 3, 1, 4), scale), "bias": jnp.zeros((4,))}},
        "batch_stats": {"bn": {"mean": jnp.arange(4.0) * scale, "var": jnp.ones((4,))}},
    }


def test_keeps_best_k_and_latest(tmp_path):
    accuracies = [0.5, 0.9, 0.7, 0.8, 0.1]
    with CheckpointStore(tmp_path / "run", keep_best=2) as store:
        for step, acc in enumerate(accuracies):
            store.save(step, variables=_variables(step), network=NETWORK, metrics={"val_accuracy": acc})
            store.wait()
        assert store.best_step() == 1
        assert store.latest_step() == 4
        assert sorted(store.steps()) == [1, 3, 4]  # best two (0.9, 0.8) and the latest
        assert store.resolve("best") == 1 and store.resolve(None) == store.resolve("latest") == 4


def test_best_falls_back_to_latest_without_metrics(tmp_path):
    """An import (train.import_torch) records no validation accuracy: 'best' then means its latest step, the
    one rule of CheckpointStore.resolve that export, transfer and evaluation share."""
    with CheckpointStore(tmp_path / "run") as store:
        for step in (3, 5):
            store.save(step, variables=_variables(step), network=NETWORK)
            store.wait()
        assert store.best_step() is None and store.resolve("best") == 5
        with pytest.raises(CheckpointError, match="no step 4; saved steps are"):
            store.resolve(4)


def test_restore_into_explicit_target_round_trips(tmp_path):
    variables = _variables(2.5)
    train = {"step": jnp.asarray(7), "epoch": jnp.asarray(1), "opt": {"mu": jnp.ones((5,))}}
    config = {"lr": 1e-3, "sizes": (64, 64), "path": pathlib.Path("/x")}
    with CheckpointStore(tmp_path / "run") as store:
        store.save(7, variables=variables, network=NETWORK, train=train, config=config,
                   data={"iterator": '{"pos": 3}'}, metrics={"val_accuracy": 0.5})
    store = CheckpointStore(tmp_path / "run", read_only=True)
    restored = store.restore_variables(_variables(0.0))
    np.testing.assert_array_equal(restored["params"]["conv"]["kernel"], variables["params"]["conv"]["kernel"])
    np.testing.assert_array_equal(restored["batch_stats"]["bn"]["mean"], variables["batch_stats"]["bn"]["mean"])
    assert int(store.restore_train(train)["step"]) == 7
    assert store.read_json("network") == NETWORK
    assert store.read_json("config") == {"lr": 1e-3, "sizes": [64, 64], "path": "/x"}
    assert store.read_json("data") == {"iterator": '{"pos": 3}'}
    store.close()


def test_relative_path_is_made_absolute(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with CheckpointStore("rel/run") as store:
        store.save(0, variables=_variables(), network=NETWORK)
    assert (tmp_path / "rel" / "run" / "0" / "variables").is_dir()


def test_mismatched_network_names_first_bad_path(tmp_path):
    with CheckpointStore(tmp_path / "run") as store:
        store.save(0, variables=_variables(), network=NETWORK)
    store = CheckpointStore(tmp_path / "run", read_only=True)
    wrong_shape = _variables()
    wrong_shape["params"]["conv"]["kernel"] = jnp.zeros((3, 3, 4, 4))
    with pytest.raises(CheckpointError, match=r"params/conv/kernel.*\(3, 3, 1, 4\).*\(3, 3, 4, 4\)"):
        store.restore_variables(wrong_shape)
    extra = _variables()
    extra["params"]["head"] = {"kernel": jnp.zeros((1, 1, 4, 1))}
    with pytest.raises(CheckpointError, match=r"params/head/kernel"):
        store.restore_variables(extra)
    with pytest.raises(CheckpointError, match="not resumable"):
        store.restore_train({"step": jnp.asarray(0)})
    store.close()


def test_missing_directory_is_a_clear_error(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint directory"):
        CheckpointStore(tmp_path / "nope", read_only=True)


def test_killed_during_save_leaves_previous_step_readable(tmp_path):
    """A process killed mid-save (SIGKILL while orbax writes step 1) must leave step 0 intact."""
    run = tmp_path / "run"
    with CheckpointStore(run) as store:
        store.save(0, variables=_variables(1.0), network=NETWORK)
    script = textwrap.dedent(f"""
        import os, signal, jax.numpy as jnp
        from jaxgrasp.checkpoint import CheckpointStore
        store = CheckpointStore({str(run)!r})
        big = {{"params": {{"conv": {{"kernel": jnp.ones((3, 3, 1, 4)), "bias": jnp.zeros((4,))}},
                          "pad": {{"w": jnp.ones((4096, 4096))}}}},
               "batch_stats": {{"bn": {{"mean": jnp.zeros((4,)), "var": jnp.ones((4,))}}}}}}
        store.save(1, variables=big, network={{"name": "toy", "options": {{}}}})
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode != 0
    assert any("tmp" in name for name in os.listdir(run)), "the kill should have interrupted the save"
    store = CheckpointStore(run, read_only=True)
    assert store.latest_step() == 0
    restored = store.restore_variables(_variables(0.0))
    np.testing.assert_array_equal(restored["params"]["conv"]["kernel"], np.ones((3, 3, 1, 4)))
    store.close()
    with CheckpointStore(run) as store:  # a writer cleans the half-written step away and carries on
        store.save(2, variables=_variables(3.0), network=NETWORK)
    assert CheckpointStore(run, read_only=True).latest_step() == 2
