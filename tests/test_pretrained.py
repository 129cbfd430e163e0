"""The models shipped in jaxgrasp/pretrained: registry, sha256, loading by name, and real-frame sanity checks."""

import shutil

import jax
import numpy as np
import pytest

from jaxgrasp import models, pretrained


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


@pytest.mark.parametrize("name", pretrained.names())
def test_each_shipped_model_loads_and_its_sha256_holds(name):
    entry = pretrained.get(name)
    assert pretrained.sha256_of(entry.path) == entry.sha256
    assert entry.path.stat().st_size < 2_000_000  # small enough for the wheel and the repository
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
        pretrained.checkpoint_dir(name)
    (copy / pretrained.get(name).file).unlink()
    with pytest.raises(pretrained.PretrainedError, match="missing from the install"):
        pretrained.load_variables(name)
    assert not cache.exists() or not any(cache.rglob("*.ckpt"))  # nothing half-written into the cache


def test_checkpoint_dir_is_written_once_and_restores_the_shipped_variables(cache):
    from jaxgrasp.checkpoint import read_checkpoint

    name = "squeezenet-cornell-depth"
    path = pretrained.resolve(pretrained.PREFIX + name)
    assert pretrained.resolve(path) == path and pretrained.resolve("checkpoints/x.ckpt") == "checkpoints/x.ckpt"
    stamp = sorted(p.stat().st_mtime_ns for p in cache.rglob("*") if p.is_file())
    assert pretrained.checkpoint_dir(name) == pretrained.checkpoint_dir(name)
    assert sorted(p.stat().st_mtime_ns for p in cache.rglob("*") if p.is_file()) == stamp  # reused, not rewritten
    checkpoint = read_checkpoint(path)
    network, variables, config = checkpoint.network, checkpoint.variables, checkpoint.config
    assert network == dict(pretrained.get(name).network)
    assert config["input_size"] == 300 and config["use_depth"] and not config["use_rgb"]
    _, shipped = pretrained.load_variables(name)
    for a, b in zip(jax.tree_util.tree_leaves(variables), jax.tree_util.tree_leaves(shipped)):
        np.testing.assert_array_equal(np.asarray(a), b)


@pytest.mark.slow
def test_authors_depth_model_grasps_the_real_cornell_frames(real_data, cache):
    """The authors' protocol (GG-CNN's label-centred 300 px crop): the best grasp is correct on both frames."""
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    metrics = evaluate_checkpoint(pretrained.resolve("pretrained:squeezenet-cornell-depth"), step="latest",
                                  dataset="cornell", dataset_path=str(real_data / "cornell"), crop="label-centre",
                                  say=lambda *a: None)
    assert metrics["val_images"] == 2 and metrics["per_image_top1"] == [True, True]
