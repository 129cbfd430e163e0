"""jaxgrasp.models: registry, shapes, parameter counts (Table 1), layers and the upsample index rule."""

import json
import subprocess
import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp import models
from jaxgrasp.grasp import NUM_ANGLE_CLASSES
from jaxgrasp.models import layers

NAMES = ("squeezenet", "cbam-squeezenet", "cbam-aspp-squeezenet")


def _key(seed):
    """An 'rbg' key: layer tests only need some init, and threefry's initialisers take seconds to compile."""
    return jax.random.key(seed, impl="rbg")


def _shapes(model, size=(67, 67), batch=2, train=False):
    """Output shapes from an abstract forward pass (no compilation)."""
    variables = jax.eval_shape(lambda k, x: model.init(k, x, train=False), jax.random.key(0),
                               jax.ShapeDtypeStruct((1, 32, 32, model.in_channels), jnp.float32))
    x = jax.ShapeDtypeStruct((batch, *size, model.in_channels), jnp.float32)
    if train:
        out, _ = jax.eval_shape(lambda v, i: model.apply(v, i, train=True, mutable=["batch_stats"]), variables, x)
    else:
        out = jax.eval_shape(lambda v, i: model.apply(v, i, train=False), variables, x)
    return {k: v.shape for k, v in out.items()}, variables


def _count(params):
    return sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(params))


def test_squeezenet_has_the_authors_209176_parameters():
    _, variables = _shapes(models.build("squeezenet"))
    assert _count(variables["params"]) == 209_176
    assert models.count_params(variables["params"]) == 209_176


def test_init_variables_gives_params_and_torch_initial_statistics():
    model = models.build("squeezenet")
    variables = models.init_variables(model, jax.random.key(0))
    assert set(variables) == {"params", "batch_stats"}
    assert models.count_params(variables["params"]) == 209_176
    stem_stats = variables["batch_stats"]["stem"]["bn"]
    np.testing.assert_array_equal(stem_stats["mean"], np.zeros(48, np.float32))
    np.testing.assert_array_equal(stem_stats["var"], np.ones(48, np.float32))
    assert variables["params"]["stem"]["conv"]["kernel"].shape == (3, 3, 1, 48)
    assert set(variables["params"]["fire2"]) == {"squeeze", "expand_1x1", "expand_3x3"}


def test_init_variables_is_flax_init_at_any_size_and_compiles_once_per_network():
    """The init is traced at one small size: the values are flax's own init at the run's size, and a second
    init of an equal network (another key, another instance) reuses the compiled program."""
    from jaxgrasp.models.registry import _init

    model = models.build("squeezenet", in_channels=3)
    variables = models.init_variables(model, jax.random.key(7))
    direct = jax.jit(lambda key: model.init(key, jnp.zeros((1, 40, 48, 3)), train=False))(jax.random.key(7))
    assert jax.tree.structure(variables) == jax.tree.structure(dict(direct))
    for ours, flax_own in zip(jax.tree.leaves(variables), jax.tree.leaves(dict(direct))):
        np.testing.assert_array_equal(ours, flax_own)
    compiled = _init._cache_size()
    again = models.init_variables(models.build("squeezenet", in_channels=3), jax.random.key(8))
    assert _init._cache_size() == compiled
    assert not np.array_equal(again["params"]["stem"]["conv"]["kernel"], variables["params"]["stem"]["conv"]["kernel"])


@pytest.mark.parametrize("name,in_channels,sizes", [
    ("squeezenet", 1, [(67, 67), (64, 96), (33, 41)]),
    ("cbam-squeezenet", 3, [(67, 67), (41, 33)]),
    ("cbam-aspp-squeezenet", 4, [(67, 67), (64, 96)]),
])
def test_outputs_are_input_sized_maps_for_any_size(name, in_channels, sizes):
    model = models.build(name, in_channels=in_channels)
    for size in sizes:
        shapes, _ = _shapes(model, size)
        assert shapes == {k: (2, *size, 1) for k in ("quality", "cos", "sin", "width")}


@pytest.mark.parametrize("name", NAMES)
def test_classification_head_gives_19_logits_instead_of_cos_sin(name):
    model = models.build(name, head="classification")
    shapes, variables = _shapes(model, (67, 67))
    assert shapes == {"quality": (2, 67, 67, 1), "angle_logits": (2, 67, 67, NUM_ANGLE_CLASSES),
                      "width": (2, 67, 67, 1)}
    assert NUM_ANGLE_CLASSES == 19
    assert variables["params"]["angle_output"]["kernel"].shape == (1, 1, 4, 19)
    assert "cos_output" not in variables["params"] and "sin_output" not in variables["params"]


def test_train_mode_needs_mutable_batch_stats_and_returns_them():
    model = models.build("cbam-aspp-squeezenet")
    shapes, variables = _shapes(model, (64, 64), batch=1, train=True)
    assert shapes["quality"] == (1, 64, 64, 1)
    with pytest.raises(Exception, match="batch_stats"):
        jax.eval_shape(lambda v, x: model.apply(v, x, train=True), variables,
                       jax.ShapeDtypeStruct((1, 64, 64, 1), jnp.float32))


def test_wrong_input_channels_is_refused_with_the_shape():
    model = models.build("squeezenet", in_channels=4)
    x = jax.ShapeDtypeStruct((1, 64, 64, 1), jnp.float32)
    with pytest.raises(ValueError, match=r"4 channel\(s\).*\(1, 64, 64, 1\)"):
        jax.eval_shape(lambda inp: model.init(jax.random.key(0), inp), x)


@pytest.mark.parametrize("name,options", [
    ("squeezenet", {}),
    ("cbam-squeezenet", {"head": "classification", "in_channels": 3}),
    ("cbam-aspp-squeezenet", {"aspp_rates": [2, 4, 8], "aspp_placement": "fire9", "aspp_channels": 16,
                              "in_channels": 4}),
])
def test_describe_is_json_and_rebuilds_the_same_network(name, options):
    model = models.build(name, **options)
    spec = models.describe(model)
    assert spec["name"] == name
    spec = json.loads(json.dumps(spec))
    assert models.build(spec["name"], **spec["options"]) == model
    assert models.build(**spec) == model
    assert models.build_network(spec) == model
    for key, value in options.items():
        assert spec["options"][key] == value


def test_describe_records_resolved_defaults():
    spec = models.describe(models.build("cbam-aspp-squeezenet"))
    assert spec["options"] == {"in_channels": 1, "head": "regression", "cbam_reduction": 16, "aspp_rates": [6, 12, 18],
                               "aspp_placement": "conv10", "aspp_channels": 4, "head_features": 4}


def test_head_features_widens_conv10_and_the_aspp_on_it():
    model = models.build("cbam-aspp-squeezenet", head="classification", head_features=32)
    assert models.describe(model)["options"]["aspp_channels"] == 32
    params = models.abstract_variables(model)["params"]
    assert params["conv10"]["kernel"].shape == (1, 1, 256, 32)
    assert params["angle_output"]["kernel"].shape == (1, 1, 32, NUM_ANGLE_CLASSES)
    # The shapes alone are checked: traced, not run (running it op by op compiles every op)
    out = jax.eval_shape(lambda v: model.apply(v, jnp.zeros((2, 64, 64, 1))), models.abstract_variables(model))
    assert out["angle_logits"].shape == (2, 64, 64, NUM_ANGLE_CLASSES) and out["quality"].shape == (2, 64, 64, 1)
    with pytest.raises(ValueError, match="head_features must be a positive integer"):
        models.build("squeezenet", head_features=0)


@pytest.mark.parametrize("call,message", [
    (lambda: models.build("resnet"), "unknown network 'resnet'"),
    (lambda: models.build("squeezenet", aspp_rates=(1, 2)), r"takes no option\(s\) \['aspp_rates'\]"),
    (lambda: models.build("squeezenet", head="polar"), "head must be one of"),
    (lambda: models.build("cbam-aspp-squeezenet", aspp_placement="stem"), "aspp_placement must be one of"),
    (lambda: models.build("cbam-aspp-squeezenet", aspp_rates=(6, 0)), "aspp_rates must be a positive integer"),
    (lambda: models.build("squeezenet", in_channels=0), "in_channels must be a positive integer"),
])
def test_build_refuses_bad_names_and_options(call, message):
    with pytest.raises(ValueError, match=message):
        call()


# -- parameter table (the paper's Table 1) ----------------------------------------------------------------

def _table(name, **options):
    model = models.build(name, **options)
    _, variables = _shapes(model, (32, 32))
    return models.param_table(model, variables)


def test_param_table_squeezenet_counts_209176_both_ways():
    table = _table("squeezenet")
    assert table.unique_total == table.per_call_total == 209_176
    assert [r.module for r in table.rows][:3] == ["stem", "fire2", "fire3"]
    assert table.row("stem").unique == 48 * 9 + 48 + 2 * 48


def test_param_table_cbam_squeezenet_per_call_is_the_papers_226332():
    table = _table("cbam-squeezenet")
    assert table.per_call_total == 226_332
    assert table.unique_total == 217_852
    # The shared MLPs (48->3->48 and 256->16->256, bias-free) run twice; the 7x7 spatial convs once.
    assert table.row("cbam1").unique == 2 * 48 * 3 + 2 * 49
    assert table.row("cbam1").per_call == 2 * (2 * 48 * 3) + 2 * 49
    assert table.row("cbam2").per_call - table.row("cbam2").unique == 2 * 256 * 16
    assert [r.module for r in table.rows].index("cbam1") == 1


def test_param_table_aspp_cost_on_conv10_and_on_fire9():
    table = _table("cbam-aspp-squeezenet")
    assert table.row("aspp").unique == table.row("aspp").per_call == 592
    assert (table.unique_total, table.per_call_total) == (218_444, 226_924)
    fire9 = _table("cbam-aspp-squeezenet", aspp_placement="fire9", aspp_channels=8)
    assert "conv10" not in [r.module for r in fire9.rows]
    assert fire9.row("aspp").unique == 8 * 256 + 3 * 9 * 256 * 8 + 8 * 256 + 5 * 8 * 4 + 2 * (5 * 8 + 4)


def test_param_table_counts_real_calls_of_a_shared_module():
    class Twice(nn.Module):
        in_channels: int = 3  # param_table builds its probe input from it

        @nn.compact
        def __call__(self, x, train=False):
            dense = nn.Dense(3, name="shared")
            return dense(dense(x)) + nn.Dense(3, name="once")(x)

    model = Twice()
    variables = model.init(jax.random.key(0), jnp.zeros((1, 32, 32, 3)))
    table = models.param_table(model, variables)
    assert table.row("shared").unique == 12 and table.row("shared").per_call == 24
    assert table.row("once").per_call == 12


def test_param_table_text_lists_modules_and_totals():
    text = _table("cbam-squeezenet").text()
    lines = text.splitlines()
    assert lines[0].split() == ["module", "unique", "per", "call"]
    assert lines[-1].split() == ["total", "217,852", "226,332"]
    assert any(line.split() == ["cbam2", "8,290", "16,482"] for line in lines)


# -- layers --------------------------------------------------------------------------------------------

def test_nearest_indices_follow_torchs_float32_rule_not_the_exact_or_half_pixel_one():
    idx = layers.nearest_indices(37, 300)
    assert idx[0] == 0 and idx[-1] == 36 and np.all(np.diff(idx) >= 0)
    np.testing.assert_array_equal(idx, np.floor(np.arange(300, dtype=np.float32) * (np.float32(37) / np.float32(300))))
    # jax.image.resize's half-pixel centres pick other rows for 37 -> 300
    src = jnp.arange(37, dtype=jnp.float32)[None, :, None, None]
    half = np.asarray(jax.image.resize(src, (1, 300, 1, 1), "nearest"))[0, :, 0, 0].astype(int)
    assert not np.array_equal(idx, half)
    # torch works in float32: floor(41 * float32(2/82)) is 0, where the exact 41*2//82 is 1
    assert layers.nearest_indices(2, 82)[41] == 0 and 41 * 2 // 82 == 1


@pytest.mark.parametrize("shape, size", [((3, 5), (7, 11)), ((4, 5), (16, 15)), ((16, 16), (128, 128))])
def test_upsample_nearest_gathers_rows_and_columns(shape, size):
    """Odd ratios take the gather, integer factors (both axes, or one) the repeat: both follow torch's rule."""
    x = jnp.arange(shape[0] * shape[1], dtype=jnp.float32).reshape(1, *shape, 1)
    y = layers.upsample_nearest(x, size)
    rows, cols = layers.nearest_indices(shape[0], size[0]), layers.nearest_indices(shape[1], size[1])
    np.testing.assert_array_equal(np.asarray(y)[0, :, :, 0], np.asarray(x)[0, :, :, 0][np.ix_(rows, cols)])
    # and the gradient: each source pixel collects the sum over its copies
    weights = np.arange(size[0] * size[1], dtype=np.float32).reshape(size)
    g = jax.grad(lambda v: jnp.sum(layers.upsample_nearest(v, size)[0, :, :, 0] * weights))(x)
    want = np.zeros(shape)
    np.add.at(want, (rows[:, None], cols[None, :]), weights)
    np.testing.assert_allclose(np.asarray(g)[0, :, :, 0], want)


def test_cbam_matches_its_formula():
    x = jax.random.normal(jax.random.key(1), (2, 9, 7, 8))
    module = layers.CBAM()
    variables = jax.jit(module.init)(_key(2), x)
    p = jax.tree_util.tree_map(np.asarray, variables["params"])
    w1 = p["channel"]["fc1"]["kernel"][0, 0]  # (8, max(8 // 16, 1) = 1)
    w2 = p["channel"]["fc2"]["kernel"][0, 0]
    assert w1.shape == (8, 1)
    xn = np.asarray(x, np.float64)

    def mlp(v):
        return np.maximum(v @ w1, 0) @ w2

    ca = 1 / (1 + np.exp(-(mlp(xn.mean((1, 2))) + mlp(xn.max((1, 2))))))
    xc = xn * ca[:, None, None, :]
    pooled = np.stack([xc.mean(-1), xc.max(-1)], -1)
    pooled = np.pad(pooled, ((0, 0), (3, 3), (3, 3), (0, 0)))
    k = p["spatial"]["conv"]["kernel"][..., 0]  # (7, 7, 2)
    s = np.zeros(xc.shape[:3])
    for i in range(7):
        for j in range(7):
            s += (pooled[:, i:i + 9, j:j + 7, :] * k[i, j]).sum(-1)
    expected = xc / (1 + np.exp(-s))[..., None]
    np.testing.assert_allclose(np.asarray(jax.jit(module.apply)(variables, x)), expected, rtol=1e-4, atol=1e-5)


def test_conv_bn_running_average_uses_torchs_momentum():
    unit = layers.ConvBN(4, 1)
    x = jax.random.normal(jax.random.key(3), (3, 5, 5, 2)) * 2 + 1
    variables = jax.jit(unit.init)(_key(4), x)
    _, updates = jax.jit(lambda v, i: unit.apply(v, i, train=True, mutable=["batch_stats"]))(variables, x)
    z = np.asarray(nn.Conv(4, (1, 1)).apply({"params": variables["params"]["conv"]}, x))
    np.testing.assert_allclose(updates["batch_stats"]["bn"]["mean"], 0.1 * z.mean((0, 1, 2)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(updates["batch_stats"]["bn"]["var"], 0.9 + 0.1 * z.var((0, 1, 2)), rtol=1e-5)


def test_aspp_trains_with_batch_one_despite_its_pooling_bn():
    aspp = layers.ASPP(features=4, channels=4, rates=(1, 2, 3))
    x = jax.random.normal(jax.random.key(5), (1, 6, 6, 4))
    variables = jax.jit(aspp.init)(_key(6), x)
    y, updates = jax.jit(lambda v, i: aspp.apply(v, i, train=True, mutable=["batch_stats"]))(variables, x)
    assert y.shape == (1, 6, 6, 4) and bool(jnp.all(jnp.isfinite(y)))
    assert set(updates["batch_stats"]) == {"branch_1x1", "atrous_0", "atrous_1", "atrous_2", "pooling", "project"}
    assert all("bias" not in p["conv"] for p in variables["params"].values())


def test_importing_models_does_not_import_torch():
    code = "import sys, jaxgrasp.models, jaxgrasp.models.losses; assert 'torch' not in sys.modules, 'torch imported'"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_random_and_abstract_variables_have_the_init_structure():
    model = models.build("cbam-squeezenet")
    variables = models.random_variables(model, seed=1)
    _, shapes = _shapes(model, (32, 32))
    expected = {c: shapes[c] for c in ("params", "batch_stats")}
    assert jax.tree_util.tree_structure(variables) == jax.tree_util.tree_structure(expected)
    assert jax.tree_util.tree_map(lambda a: a.shape, models.abstract_variables(model)) == \
        jax.tree_util.tree_map(lambda a: a.shape, expected)
    var = np.asarray(variables["batch_stats"]["stem"]["bn"]["var"])
    assert var.min() >= 0.5 and var.max() <= 1.5 and var.std() > 0


@pytest.mark.parametrize("name, options", [("squeezenet", {}), ("cbam-aspp-squeezenet", {"head": "classification",
                                                                                          "head_features": 32}),
                                           ("cbam-aspp-squeezenet", {"aspp_placement": "fire9", "in_channels": 4})])
def test_folded_batchnorm_gives_the_same_maps_without_batchnorms(name, options):
    from jaxgrasp.models.fold import fold_batchnorm

    model = models.build(name, **options)
    variables = models.random_variables(model, 3)  # non-trivial running statistics, scales and biases
    folded_model, folded = fold_batchnorm(model, variables)
    assert set(folded) == {"params"}
    paths = ["/".join(k.key for k in path) for path, _ in jax.tree_util.tree_leaves_with_path(folded)]
    assert not any("/bn/" in p for p in paths) and "params/fire2/squeeze/conv/bias" in paths
    x = jax.random.normal(jax.random.key(0), (2, 48, 48, model.in_channels))
    want = model.apply(variables, x, train=False)
    got = folded_model.apply(folded, x, train=False)
    for key in want:
        scale = float(jnp.max(jnp.abs(want[key]))) or 1.0
        np.testing.assert_allclose(got[key], want[key], atol=1e-4 * scale, rtol=0, err_msg=key)
    with pytest.raises(ValueError, match="inference only"):
        folded_model.apply(folded, x, train=True)
    with pytest.raises(ValueError, match="already folded"):
        fold_batchnorm(folded_model, folded)


@pytest.mark.parametrize("shape, k", [((2, 20, 17, 2), 7), ((1, 9, 12, 3), 3)])
def test_few_channel_conv_and_its_gradients_are_xlas_convolution(shape, k):
    """CBAM's spatial conv as shifted planes: the map and both gradients of an XLA 'same' convolution."""
    x = jax.random.normal(jax.random.key(0), shape)
    kernel = jax.random.normal(jax.random.key(1), (k, k, shape[-1], 1))
    cotangent = jax.random.normal(jax.random.key(2), shape[:3] + (1,))
    xla = lambda x, w: jax.lax.conv_general_dilated(x, w, (1, 1), [(k // 2, k // 2)] * 2,  # noqa: E731
                                                    dimension_numbers=("NHWC", "HWIO", "NHWC"))
    np.testing.assert_allclose(layers.few_channel_conv(x, kernel), xla(x, kernel), rtol=1e-5, atol=1e-5)
    for got, want in zip(jax.grad(lambda x, w: jnp.sum(layers.few_channel_conv(x, w) * cotangent), (0, 1))(x, kernel),
                         jax.grad(lambda x, w: jnp.sum(xla(x, w) * cotangent), (0, 1))(x, kernel)):
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * float(jnp.abs(want).max()))


class _SpatialAttentionAsNnConv(nn.Module):
    """SpatialAttention as it was: flax's nn.Conv."""

    @nn.compact
    def __call__(self, x):
        pooled = jnp.concatenate([jnp.mean(x, axis=-1, keepdims=True), jnp.max(x, axis=-1, keepdims=True)], axis=-1)
        return nn.sigmoid(layers.conv(1, 7, use_bias=False, name="conv")(pooled))


def test_spatial_attention_keeps_nn_conv_parameters_and_maps():
    """Same parameter tree and initial values as with nn.Conv (checkpoints and the torch mirror do not change)."""
    x = jax.random.normal(jax.random.key(0), (2, 24, 20, 6))
    ours = layers.SpatialAttention().init(jax.random.key(3), x)
    theirs = _SpatialAttentionAsNnConv().init(jax.random.key(3), x)
    assert jax.tree.structure(ours) == jax.tree.structure(theirs)
    np.testing.assert_array_equal(ours["params"]["conv"]["kernel"], theirs["params"]["conv"]["kernel"])
    np.testing.assert_allclose(layers.SpatialAttention().apply(ours, x), _SpatialAttentionAsNnConv().apply(ours, x),
                               rtol=1e-5, atol=1e-6)


def test_max_pool_is_torchs_floor_mode_and_trains_as_reduce_window_max_does():
    """`max_pool_2x2` (a max over a reshape, for speed) gives the maps of flax's reduce_window pooling, drops
    an odd last row and column as torch's floor mode does, and routes the gradient as reduce_window does (to
    each window's maximum, none to the dropped row and column): by the chain rule, the networks, which pool
    with it, then have the gradients of networks built with flax's pooling."""
    x = jax.random.normal(jax.random.key(0), (2, 7, 9, 3))
    expected = np.asarray(x)[:, :6, :8].reshape(2, 3, 2, 4, 2, 3).max(axis=(2, 4))
    np.testing.assert_array_equal(np.asarray(layers.max_pool_2x2(x)), expected)
    flax_pool = lambda h: nn.max_pool(h, (2, 2), strides=(2, 2), padding="VALID")  # noqa: E731
    np.testing.assert_array_equal(np.asarray(layers.max_pool_2x2(x)), np.asarray(flax_pool(x)))

    cotangent = jax.random.normal(jax.random.key(1), expected.shape)
    ours = np.asarray(jax.vjp(layers.max_pool_2x2, x)[1](cotangent)[0])
    reference = np.asarray(jax.vjp(flax_pool, x)[1](cotangent)[0])
    np.testing.assert_array_equal(ours, reference)
    assert not ours[:, 6:].any() and not ours[:, :, 8:].any()  # the dropped row and column: no gradient
    windows = ours[:, :6, :8].reshape(2, 3, 2, 4, 2, 3)  # each window passes its cotangent to one element
    np.testing.assert_array_equal((windows != 0).sum(axis=(2, 4)), np.ones((2, 3, 4, 3)))
    np.testing.assert_array_equal(windows.sum(axis=(2, 4)), np.asarray(cotangent))

    from jaxgrasp.models import squeezenet

    assert squeezenet.max_pool_2x2 is layers.max_pool_2x2  # the networks pool with it
