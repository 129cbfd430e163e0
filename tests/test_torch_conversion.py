"""jaxgrasp.torch: the mirrors, jax <-> torch conversion, the authors' weights and train.import_torch."""

import functools
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import cv2  # noqa: E402

from jaxgrasp import models  # noqa: E402
from jaxgrasp import torch as jt  # noqa: E402
from jaxgrasp.data.depth import inpaint_depth, normalise_depth  # noqa: E402

torch.set_num_threads(2)
TOL = 1e-4
SPECS = {
    "squeezenet": {"name": "squeezenet", "options": {}},
    "cbam-squeezenet": {"name": "cbam-squeezenet", "options": {}},
    "cbam-aspp-squeezenet": {"name": "cbam-aspp-squeezenet", "options": {}},
    # one variant that covers the class head, RGB-D input and the ASPP in place of conv10
    "class-rgbd-aspp-fire9": {"name": "cbam-aspp-squeezenet",
                              "options": {"head": "classification", "in_channels": 4, "aspp_placement": "fire9",
                                          "aspp_rates": [1, 2, 3]}},
}


@functools.lru_cache(maxsize=None)
def _model(key):
    return models.build_network(SPECS[key])


@functools.lru_cache(maxsize=None)
def _forward(key):
    """One jitted eval forward per network, shared by every test (compiled once per input shape)."""
    model = _model(key)
    return jax.jit(lambda v, x: model.apply(v, x, train=False))


def _torch_net(key, variables):
    net = jt.mirror(_model(key))
    net.load_state_dict(jt.jax_to_torch(variables, _model(key)), strict=True)
    return net.eval()


def _assert_same_maps(key, variables, net, x):
    ref = jt.run_torch(net, x)
    got = _forward(key)(variables, jnp.asarray(x))
    assert set(ref) == set(got) == set(models.output_names(_model(key).head))
    for k in ref:
        assert ref[k].shape == got[k].shape
        diff = float(np.max(np.abs(ref[k] - np.asarray(got[k]))))
        assert diff < TOL, f"{key} {k} at {x.shape}: max |torch - jax| = {diff}"
    return ref


def _input(size, channels, seed=0, batch=2):
    return np.random.default_rng(seed).uniform(-1, 1, (batch, size, size, channels)).astype(np.float32)


@pytest.mark.parametrize("key", ["squeezenet", "cbam-squeezenet", "cbam-aspp-squeezenet"])
def test_random_weights_give_the_same_maps_in_torch_and_jax(key):
    variables = models.random_variables(_model(key), seed=1)
    net = _torch_net(key, variables)
    for size in (64, 67):
        _assert_same_maps(key, variables, net, _input(size, _model(key).in_channels))


def test_class_head_rgbd_and_fire9_aspp_give_the_same_maps():
    key = "class-rgbd-aspp-fire9"
    variables = models.random_variables(_model(key), seed=2)
    net = _torch_net(key, variables)
    assert net.output_names == ("quality", "angle_logits", "width")
    ref = _assert_same_maps(key, variables, net, _input(67, 4, batch=1))
    assert ref["angle_logits"].shape == (1, 67, 67, 19)


def test_squeezenet_at_300_where_the_37_to_300_upsample_matters():
    variables = models.random_variables(_model("squeezenet"), seed=3)
    _assert_same_maps("squeezenet", variables, _torch_net("squeezenet", variables), _input(300, 1, batch=1))


@pytest.mark.parametrize("key", list(SPECS))
def test_round_trips_are_bit_exact_both_ways(key):
    model = _model(key)
    variables = models.random_variables(model, seed=4)
    state = jt.jax_to_torch(variables, model)
    back = jt.torch_to_jax(state, model)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(variables)
    for a, b in zip(jax.tree_util.tree_leaves(variables), jax.tree_util.tree_leaves(back)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    fresh = jt.mirror(model).state_dict()  # torch's own init, with num_batches_tracked 0
    again = jt.jax_to_torch(jt.torch_to_jax(fresh, model), model)
    assert list(again) == list(fresh)
    assert all(torch.equal(fresh[k], again[k]) for k in fresh)


@pytest.mark.parametrize("key", list(SPECS))
def test_mirror_has_as_many_parameters_as_the_linen_module(key):
    model = _model(key)
    n_torch = sum(p.numel() for p in jt.mirror(model).parameters())
    assert n_torch == models.count_params(models.random_variables(model)["params"])


def test_key_map_reads_sequential_indices_as_conv_and_bn():
    mapping = jt.key_map(jt.build_torch("squeezenet"))
    assert mapping["stem.0.weight"] == ("params", "stem", "conv", "kernel")
    assert mapping["stem.1.weight"] == ("params", "stem", "bn", "scale")
    assert mapping["fire3.expand_3x3.1.running_var"] == ("batch_stats", "fire3", "expand_3x3", "bn", "var")
    assert mapping["conv10.bias"] == ("params", "conv10", "bias")
    assert mapping["fire9.squeeze.1.num_batches_tracked"] is None
    aspp = jt.key_map(jt.build_torch("cbam-aspp-squeezenet"))
    assert aspp["aspp.atrous.2.1.running_mean"] == ("batch_stats", "aspp", "atrous_2", "bn", "mean")
    assert aspp["cbam2.channel.fc1.weight"] == ("params", "cbam2", "channel", "fc1", "kernel")


def test_num_batches_tracked_is_dropped_on_import_and_written_on_export():
    model = _model("squeezenet")
    variables = models.random_variables(model)
    assert all(v.item() == 0 for k, v in jt.jax_to_torch(variables, model).items() if k.endswith("num_batches_tracked"))
    state = jt.jax_to_torch(variables, model, num_batches_tracked=7)
    assert state["stem.1.num_batches_tracked"].item() == 7 and state["stem.1.num_batches_tracked"].dtype == torch.int64


def test_kernels_are_transposed_oihw_to_hwio():
    model = _model("squeezenet")
    state = jt.mirror(model).state_dict()
    variables = jt.torch_to_jax(state, model)
    w = state["fire2.expand_3x3.0.weight"].numpy()  # (32, 8, 3, 3)
    k = np.asarray(variables["params"]["fire2"]["expand_3x3"]["conv"]["kernel"])  # (3, 3, 8, 32)
    assert k.shape == (3, 3, 8, 32) and k[1, 2, 5, 7] == w[7, 5, 1, 2]


@pytest.mark.parametrize("edit,message", [
    (lambda s: s.pop("fire4.squeeze.1.running_mean"), "lacks key 'fire4.squeeze.1.running_mean'"),
    (lambda s: s.__setitem__("avg.weight", torch.zeros(1)), "key 'avg.weight' is unexpected"),
    (lambda s: s.__setitem__("conv10.weight", torch.zeros(19, 256, 1, 1)),
     r"key 'conv10.weight' has shape \(19, 256, 1, 1\).*expects \(4, 256, 1, 1\)"),
])
def test_torch_to_jax_refuses_missing_unexpected_and_misshaped_keys(edit, message):
    state = jt.mirror(_model("squeezenet")).state_dict()
    edit(state)
    with pytest.raises(jt.ConversionError, match=message):
        jt.torch_to_jax(state, "squeezenet")


def test_jax_to_torch_refuses_missing_unexpected_and_misshaped_leaves():
    model = _model("squeezenet")
    variables = models.random_variables(model)
    del variables["batch_stats"]["fire2"]["squeeze"]["bn"]["var"]
    with pytest.raises(jt.ConversionError, match="lack 'batch_stats/fire2/squeeze/bn/var'"):
        jt.jax_to_torch(variables, model)
    variables = models.random_variables(model)
    variables["params"]["cbam1"] = {"x": jnp.zeros(3)}
    with pytest.raises(jt.ConversionError, match="'params/cbam1/x' is unexpected"):
        jt.jax_to_torch(variables, model)
    variables = models.random_variables(_model("cbam-squeezenet"))  # right names, but cbam's leaves are extra
    with pytest.raises(jt.ConversionError, match="params/cbam"):
        jt.jax_to_torch(variables, model)
    variables = models.random_variables(models.build("squeezenet", in_channels=3))
    with pytest.raises(jt.ConversionError, match=r"params/stem/conv/kernel' has shape \(3, 3, 3, 48\)"):
        jt.jax_to_torch(variables, model)


def test_build_torch_takes_the_same_options_and_refuses_the_same_mistakes():
    net = jt.build_torch("cbam-aspp-squeezenet", in_channels=3, head="classification", aspp_rates=(2, 4, 8))
    assert net.stem[0].in_channels == 3 and net.aspp.atrous[2][0].dilation == (8, 8)
    assert isinstance(net, jt.GraspSqueezeNetTorchClass)
    assert isinstance(jt.build_torch("squeezenet").cbam1, torch.nn.Identity)
    with pytest.raises(ValueError, match="takes no option"):
        jt.build_torch("squeezenet", aspp_rates=(1,))


@pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated")
@pytest.mark.parametrize("key", list(SPECS))
def test_mirrors_script_with_torchscript(key):
    net = jt.mirror(_model(key)).eval()
    scripted = torch.jit.script(net)
    x = torch.from_numpy(_input(33, _model(key).in_channels, batch=1).transpose(0, 3, 1, 2))
    with torch.no_grad():
        assert all(torch.allclose(a, b) for a, b in zip(scripted(x), net(x)))


def test_torch_nearest_upsample_index_rule_is_copied_exactly():
    for n_in in (1, 2, 3, 8, 9, 37, 38):
        for n_out in (5, 64, 67, 82, 123, 300):
            x = torch.arange(n_in, dtype=torch.float32).view(1, 1, n_in, 1)
            ref = torch.nn.functional.interpolate(x, size=(n_out, 1), mode="nearest").view(-1).long().numpy()
            np.testing.assert_array_equal(models.nearest_indices(n_in, n_out), ref, err_msg=f"{n_in} -> {n_out}")


def test_torch_bn_momentum_matches_flax_in_training():
    unit = models.ConvBN(4, 3)
    x = np.random.default_rng(0).normal(1, 2, (3, 6, 6, 2)).astype(np.float32)
    variables = jax.jit(unit.init)(jax.random.key(0, impl="rbg"), jnp.asarray(x))
    _, updates = unit.apply(variables, jnp.asarray(x), train=True, mutable=["batch_stats"])
    seq = jt.networks.conv_bn_relu(2, 4, 3)
    with torch.no_grad():
        seq[0].weight.copy_(torch.from_numpy(np.array(variables["params"]["conv"]["kernel"]).transpose(3, 2, 0, 1)))
        seq[0].bias.copy_(torch.from_numpy(np.array(variables["params"]["conv"]["bias"])))
    seq.train()
    seq(torch.from_numpy(x.transpose(0, 3, 1, 2)))
    np.testing.assert_allclose(updates["batch_stats"]["bn"]["mean"], seq[1].running_mean.numpy(), rtol=1e-4, atol=1e-6)
    # torch keeps the unbiased variance, flax the biased one: equal after the n / (n - 1) correction
    n = 3 * 6 * 6
    flax_batch_var = (np.asarray(updates["batch_stats"]["bn"]["var"]) - 0.9) / 0.1
    torch_batch_var = (seq[1].running_var.numpy() - 0.9) / 0.1
    np.testing.assert_allclose(flax_batch_var * n / (n - 1), torch_batch_var, rtol=1e-4)


def test_missing_torch_gives_an_install_hint():
    code = "import sys; sys.modules['torch'] = None\nimport jaxgrasp.torch"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode != 0
    assert "pip install 'jaxgrasp[torch]'" in result.stderr


# -- the authors' published weights ---------------------------------------------------------------------

def _cornell_input(real_data):
    """pcd0100's depth, in-painted, centre-cropped to 300 and normalised as GG-CNN does; and its rectangles
    in crop coordinates."""
    folder = real_data / "cornell" / "01"
    depth = cv2.imread(str(folder / "pcd0100d.tiff"), cv2.IMREAD_UNCHANGED)
    assert depth is not None and depth.shape == (480, 640), f"{folder / 'pcd0100d.tiff'} unreadable"
    depth = inpaint_depth(np.nan_to_num(depth.astype(np.float32)))
    top, left = (480 - 300) // 2, (640 - 300) // 2
    crop = normalise_depth(depth[top:top + 300, left:left + 300])
    rects = np.loadtxt(folder / "pcd0100cpos.txt").reshape(-1, 4, 2) - [left, top]
    return crop[None, :, :, None], rects


def test_authors_weights_run_the_same_in_torch_and_jax_and_find_the_object(authors_weights, real_data):
    state = jt.load_state_dict_file(authors_weights)
    net = jt.build_torch("squeezenet")
    net.load_state_dict(state, strict=True)
    variables = jt.torch_to_jax(state, "squeezenet")
    assert models.count_params(variables["params"]) == 209_176
    x, rects = _cornell_input(real_data)
    maps = _assert_same_maps("squeezenet", variables, net.eval(), x)
    q = maps["quality"][0, :, :, 0]
    row, col = np.unravel_index(np.argmax(q), q.shape)
    inside = [cv2.pointPolygonTest(r.astype(np.float32), (float(col), float(row)), False) >= 0 for r in rects]
    assert any(inside), f"quality peak at (x={col}, y={row}) is in no ground-truth rectangle"
    assert q.max() > 0.2 and np.median(q) < 0.05  # a clear peak over a near-zero background
    # GG-CNN's targets are cos(2*0) = 1 off the object, which a trained net reproduces
    assert np.median(maps["cos"]) > 0.9


def test_import_command_writes_a_checkpoint_that_restores_bit_exactly(tmp_path, capsys):
    from jaxgrasp.checkpoint import CheckpointStore
    from train import import_torch

    model = _model("cbam-squeezenet")
    variables = models.random_variables(model, seed=5)
    path = tmp_path / "weights.pt"
    torch.save(jt.jax_to_torch(variables, model), path)
    out = tmp_path / "ckpt"
    argv = ["--state-dict", str(path), "--network", "cbam-squeezenet", "--out", str(out)]
    assert import_torch.main(argv) == 0
    printed = capsys.readouterr().out
    assert "217,852 parameters" in printed and str(out) in printed
    with CheckpointStore(out, read_only=True) as store:
        assert store.read_json("network") == json.loads(json.dumps(models.describe(model)))
        spec = store.read_json("input")  # the authors' training input unless told otherwise
        assert (spec["channels"], spec["input_size"], spec["crop_size"]) == (["depth"], 300, 300)
        restored = store.restore_variables(variables)
    for a, b in zip(jax.tree_util.tree_leaves(variables), jax.tree_util.tree_leaves(restored)):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    assert import_torch.main(argv) == 2  # an existing --out needs --overwrite
    assert "already exists" in capsys.readouterr().err
    assert import_torch.main(argv[:4] + ["--out", str(tmp_path / "other"), "--network", "squeezenet"]) == 2
    assert "is unexpected" in capsys.readouterr().err
    assert not (tmp_path / "other").exists()
