"""jaxgrasp.transfer on in-memory trees: patterns and presets, loading, freeze labels, the masked optimiser,
frozen BatchNorm. No training here (tests/test_finetune.py trains)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxgrasp import models, paths, transfer
from jaxgrasp.training.config import TrainConfig

NAMES = ("squeezenet", "cbam-squeezenet", "cbam-aspp-squeezenet")
BACKBONE = {"stem", "fire2", "fire3", "fire4", "fire5", "fire6", "fire7", "fire8", "fire9"}
HEAD = {"conv10", "pos_output", "cos_output", "sin_output", "width_output"}


def _tops(paths):
    return {p.split("/")[1] for p in paths}


def _random(name, seed, **options):
    return jax.device_get(models.random_variables(models.build(name, **options), seed))


@pytest.mark.parametrize("name", NAMES)
def test_presets_select_the_right_modules_on_all_three_networks(name):
    variables = models.abstract_variables(models.build(name))
    cbam = {"cbam1", "cbam2"} if "cbam" in name else set()
    aspp = {"aspp"} if "aspp" in name else set()
    backbone, head = transfer.select(variables, "backbone"), transfer.select(variables, "head")
    assert _tops(backbone) == BACKBONE | cbam
    assert _tops(head) == HEAD | aspp
    everything = list(paths.flatten(variables))
    assert sorted(backbone + head) == sorted(everything)  # a partition
    assert transfer.select(variables, "all") == everything
    assert transfer.select(variables, "none") == [] == transfer.select(variables, ())
    # the class head's angle_output is head too
    class_vars = models.abstract_variables(models.build(name, head="classification"))
    assert "angle_output" in _tops(transfer.select(class_vars, "head"))
    assert any(p.startswith("batch_stats/fire2/") for p in backbone)
    early = transfer.select(variables, "early")  # the backbone without its top: fire8, fire9, cbam2
    assert _tops(early) == BACKBONE - {"fire8", "fire9"} | cbam - {"cbam2"} and set(early) < set(backbone)


def test_patterns_match_whole_path_parts_and_may_name_a_collection():
    tree = {"params": {"fire2": {"k": np.zeros(1)}, "fire20": {"k": np.zeros(1)}, "stem": {"conv": {
        "kernel": np.zeros(1), "bias": np.zeros(1)}, "bn": {"scale": np.zeros(1)}}},
        "batch_stats": {"stem": {"bn": {"mean": np.zeros(1), "var": np.zeros(1)}}}}
    assert transfer.select(tree, "fire2") == ["params/fire2/k"]
    assert transfer.select(tree, "fire2.*") == ["params/fire2/k", "params/fire20/k"]
    assert transfer.select(tree, ".*/kernel") == ["params/stem/conv/kernel"]
    assert transfer.select(tree, "stem/bn") == ["batch_stats/stem/bn/mean", "batch_stats/stem/bn/var",
                                                "params/stem/bn/scale"]
    assert transfer.select(tree, "batch_stats/.*") == ["batch_stats/stem/bn/mean", "batch_stats/stem/bn/var"]
    assert transfer.select(tree, ["params/stem", "fire20"]) == ["params/fire20/k", "params/stem/bn/scale",
                                                                "params/stem/conv/bias", "params/stem/conv/kernel"]
    assert transfer.select(tree, "conv") == []  # not anchored anywhere but the start
    with pytest.raises(transfer.TransferError, match=r"'fire\[2' is not a regular expression"):
        transfer.expand_patterns(["fire[2"])


def test_load_pretrained_copies_shared_leaves_and_reinitialises_the_head():
    ckpt, fresh = _random("squeezenet", 1), _random("squeezenet", 2)
    loaded, report = transfer.load_pretrained(ckpt, fresh, dont_load=["head"])
    got, src, new = paths.flatten(loaded), paths.flatten(ckpt), paths.flatten(fresh)
    assert _tops(report.loaded) == BACKBONE and _tops(report.not_loaded) == HEAD
    assert set(report.reinitialised) == set(report.not_loaded) and not report.absent and not report.left_out
    for path in report.loaded:
        np.testing.assert_array_equal(got[path], src[path])
    for path in report.not_loaded:
        np.testing.assert_array_equal(got[path], new[path])
        assert not np.array_equal(got[path], src[path]), path  # the re-initialised head is not the checkpoint's
    assert "loaded 150 leaves" in report.summary()  # 160 less 5 head convs x (kernel, bias)


def test_authors_squeezenet_into_cbam_aspp_reinitialises_cbam_and_aspp_and_the_reverse_leaves_them_out():
    squeeze, full = _random("squeezenet", 1), _random("cbam-aspp-squeezenet", 2)
    loaded, report = transfer.load_pretrained(squeeze, full)
    assert _tops(report.absent) == {"cbam1", "cbam2", "aspp"} and not report.left_out
    assert set(report.loaded) == set(paths.flatten(squeeze))
    np.testing.assert_array_equal(loaded["params"]["cbam1"]["channel"]["fc1"]["kernel"],
                                  full["params"]["cbam1"]["channel"]["fc1"]["kernel"])
    _, back = transfer.load_pretrained(full, squeeze)
    assert _tops(back.left_out) == {"cbam1", "cbam2", "aspp"} and not back.absent


def test_a_misshaped_leaf_fails_with_its_path_unless_it_is_reinitialised():
    depth, rgbd = _random("squeezenet", 1), _random("squeezenet", 2, in_channels=4)
    with pytest.raises(transfer.TransferError, match=r"'params/stem/conv/kernel' has shape \(3, 3, 1, 48\) in the "
                                                      r"checkpoint, the network expects \(3, 3, 4, 48\)"):
        transfer.load_pretrained(depth, rgbd)
    loaded, report = transfer.load_pretrained(depth, rgbd, dont_load="stem/conv/kernel")
    assert report.not_loaded == ("params/stem/conv/kernel",)
    assert loaded["params"]["stem"]["conv"]["kernel"].shape == (3, 3, 4, 48)


def test_load_pretrained_reads_an_import_torch_checkpoint(tmp_path):
    torch = pytest.importorskip("torch")
    from jaxgrasp.torch.convert import jax_to_torch
    from jaxgrasp.torch.importer import import_state_dict

    source = _random("squeezenet", 3)
    torch.save(jax_to_torch(source, "squeezenet"), tmp_path / "weights.pt")
    from jaxgrasp.checkpoint import read_checkpoint

    import_state_dict(tmp_path / "weights.pt", "squeezenet", tmp_path / "imported", check_size=32)
    imported = read_checkpoint(tmp_path / "imported")
    assert imported.network["name"] == "squeezenet"
    target = _random("cbam-aspp-squeezenet", 4)
    loaded, report = transfer.load_pretrained(imported.variables, target, dont_load="head",
                                              source=str(tmp_path / "imported"))
    assert _tops(report.loaded) == BACKBONE and _tops(report.absent) == {"cbam1", "cbam2", "aspp"}
    np.testing.assert_array_equal(loaded["batch_stats"]["fire5"]["expand_3x3"]["bn"]["var"],
                                  source["batch_stats"]["fire5"]["expand_3x3"]["bn"]["var"])


def test_frozen_leaves_get_exact_zero_updates_and_no_adam_state():
    params = _random("squeezenet", 5)["params"]
    labels = transfer.param_labels(params, "backbone")
    tx = transfer.masked_optimizer(optax.adam(0.1), labels)
    state = tx.init(params)
    grads = jax.tree_util.tree_map(lambda p: jnp.ones_like(p), params)
    updates, state = tx.update(grads, state, params)
    for path, u in paths.flatten({"params": updates}).items():
        frozen = path.split("/")[1] in BACKBONE
        assert (np.all(np.asarray(u) == 0) if frozen else np.all(np.abs(np.asarray(u)) > 0.05)), path
    stored = sum(int(np.size(x)) for x in jax.tree_util.tree_leaves(state))
    head = sum(int(np.size(x)) for m in HEAD for x in jax.tree_util.tree_leaves(params[m]))
    assert stored == 2 * head + 1  # Adam's mu and nu for the head only, plus its count
    assert transfer.masked_optimizer(optax.adam(0.1), transfer.param_labels(params, "none")) is not None
    plain = optax.adam(0.1)
    assert transfer.masked_optimizer(plain, transfer.param_labels(params, ())) is plain  # no wrapper, same tree


def test_thawing_leaves_stay_put_until_thawed_then_train_from_fresh_state():
    params = {"a": jnp.ones(3), "b": jnp.ones(3)}
    labels = transfer.param_labels(params, "b", thaw=True)
    assert labels == {"a": "trainable", "b": "thawing"}
    tx = transfer.masked_optimizer(optax.adam(0.1), labels)  # one optimiser across the thaw
    state = tx.init(params)
    structure = jax.tree_util.tree_structure(state)
    grads = {"a": jnp.ones(3), "b": jnp.ones(3)}
    seen = []
    for step in range(4):
        updates, state = tx.update(grads, state, params, thawed=step >= 2)
        assert jax.tree_util.tree_structure(state) == structure  # the same state tree before and after
        seen.append(float(jnp.abs(updates["b"]).max()))
        assert float(jnp.abs(updates["a"]).max()) == pytest.approx(0.1, rel=1e-3)
    assert seen[:2] == [0.0, 0.0]
    assert seen[2] == pytest.approx(0.1, rel=1e-3)  # Adam's first step size: its state started at the thaw


def test_frozen_batchnorm_runs_on_running_statistics_and_keeps_them():
    model = models.build("squeezenet")
    variables = _random("squeezenet", 6)
    assert transfer.frozen_batchnorm(variables, "backbone") == tuple(sorted(BACKBONE))
    frozen_bn = transfer.frozen_batchnorm(variables, ["stem", "fire[2-8]"])  # fire9's BNs stay in training
    assert frozen_bn == ("fire2", "fire3", "fire4", "fire5", "fire6", "fire7", "fire8", "stem")
    x = jnp.asarray(np.random.default_rng(0).normal(size=(2, 16, 16, 1)), jnp.float32)

    def train_forward(net):
        return jax.jit(lambda v, inp: net.apply(v, inp, train=True, mutable=["batch_stats"]))(variables, x)

    _, new = train_forward(model.clone(frozen_bn=frozen_bn))
    old, new = paths.flatten({"batch_stats": variables["batch_stats"]}), paths.flatten(new)
    for path in old:
        same = np.array_equal(np.asarray(old[path]), np.asarray(new[path]))
        assert same == (path.split("/")[1] != "fire9"), path
    # every BN frozen: train mode computes what eval mode does
    train_out, _ = train_forward(model.clone(frozen_bn=transfer.frozen_batchnorm(variables, "all")))
    eval_out = jax.jit(lambda v, inp: model.apply(v, inp, train=False))(variables, x)
    for key in eval_out:
        np.testing.assert_allclose(np.asarray(train_out[key]), np.asarray(eval_out[key]), rtol=0, atol=1e-6)


def test_frozen_bn_is_a_training_setting_outside_the_network_spec():
    model = models.build("cbam-aspp-squeezenet")
    frozen = model.clone(frozen_bn=("stem", "fire[2-9]"))
    assert models.describe(frozen) == models.describe(model)
    assert models.build(**models.describe(frozen)).frozen_bn == ()
    assert models.describe(models.build(**models.describe(frozen))) == models.describe(model)
    with pytest.raises(ValueError, match="frozen_bn"):
        jax.eval_shape(lambda: model.clone(frozen_bn=("fire[2",)).init(
            jax.random.key(0), jnp.zeros((1, 32, 32, 1))))


def test_a_half_frozen_batchnorm_is_refused():
    variables = models.abstract_variables(models.build("squeezenet"))
    with pytest.raises(transfer.TransferError, match="'stem/bn'"):
        transfer.frozen_batchnorm(variables, "batch_stats/stem/bn/mean")
    assert transfer.frozen_batchnorm(variables, ".*/kernel") == ()  # freezing convs only leaves BNs alone


def test_config_checks_patterns_and_unfreeze_after():
    with pytest.raises(ValueError, match="--freeze: pattern 'fire\\[' is not"):
        TrainConfig(freeze=("fire[",)).validate()
    with pytest.raises(ValueError, match="--unfreeze-after needs --freeze"):
        TrainConfig(unfreeze_after=2).validate()
    TrainConfig(freeze=("backbone",), reinit=("head", ".*/bn"), unfreeze_after=0).validate()



def test_plan_takes_the_transfer_decisions_of_a_run_in_one_call():
    config = TrainConfig(freeze=("stem", "fire[2-8]"), reinit=("head",), unfreeze_after=1, batches_per_epoch=3)
    ckpt, fresh = _random("squeezenet", 1), _random("squeezenet", 2)
    plan = transfer.plan(config, fresh, ckpt, source="pre.ckpt")
    assert plan.report.source == "pre.ckpt" and _tops(plan.report.not_loaded) == HEAD
    np.testing.assert_array_equal(plan.variables["params"]["fire9"]["squeeze"]["conv"]["kernel"],
                                  ckpt["params"]["fire9"]["squeeze"]["conv"]["kernel"])
    assert plan.frozen_bn == transfer.frozen_batchnorm(fresh, config.freeze)
    assert set(jax.tree_util.tree_leaves(plan.labels)) == {"trainable", "thawing"}
    assert (plan.thaw_epoch, plan.thaw_step) == (1, 3) and not plan.thawed(0) and plan.thawed(1)
    assert plan.trainable(1) is None and plan.trainable(0)["fire9"]["squeeze"]["conv"]["kernel"]
    assert not plan.trainable(0)["fire8"]["squeeze"]["conv"]["kernel"]
    assert any(line.startswith("frozen: ") and "(until epoch 1)" in line for line in plan.summary())
    scratch = transfer.plan(TrainConfig(), fresh)
    assert scratch.labels is None and scratch.report is None and scratch.frozen_bn == () and scratch.thawed(0)
    assert scratch.summary() == [] and scratch.variables == fresh


def test_pattern_errors_name_the_pattern_and_presets_expand_in_place():
    assert transfer.expand_patterns(["early", "conv10", "stem"]) == ("stem", "cbam1", "fire[2-7]", "conv10")
    with pytest.raises(transfer.TransferError) as info:
        transfer.expand_patterns(["stem", 3])
    assert str(info.value) == ("a pattern is a string (a preset ['all', 'backbone', 'early', 'head', 'none'] or a "
                               "regular expression), got 3")
    variables = models.abstract_variables(models.build("squeezenet"))
    modules = ("fire2, fire3, fire4, fire5, fire6, fire7, fire8, fire9, stem, conv10, cos_output, pos_output, "
               "sin_output, width_output")
    with pytest.raises(transfer.TransferError) as info:
        transfer.check_patterns_match(variables, **{"--freeze": ["stem", "nosuch"]})
    assert str(info.value) == f"--freeze 'nosuch' matches none of the network's 160 leaves (its modules: {modules})"
    transfer.check_patterns_match(variables, **{"--freeze": ["none", "backbone"], "--reinit": None})
    for flag, config in (("--freeze", TrainConfig(freeze=("fire10",))), ("--reinit", TrainConfig(reinit=("fire10",)))):
        with pytest.raises(transfer.TransferError, match=f"^{flag} 'fire10' matches none"):
            transfer.plan(config, variables)
    with pytest.raises(transfer.TransferError) as info:
        transfer.masked_optimizer(optax.adam(0.1), {"a": "frozen", "b": "trained"})
    assert str(info.value) == "labels must be 'trainable', 'frozen' or 'thawing', got ['trained']"


def test_load_report_and_plan_summaries_say_what_was_done():
    squeeze, full = _random("squeezenet", 1), _random("cbam-aspp-squeezenet", 2)
    tops = "fire2, fire3, fire4, fire5, fire6, fire7, fire8, fire9, stem, conv10, cos_output, pos_output, sin_output"
    _, report = transfer.load_pretrained(full, squeeze)
    assert report.summary() == (f"loaded 160 leaves from the given variables ({tops}, width_output)\n"
                                "re-initialised 0: by pattern 0 (-), absent from the checkpoint 0 (-)\n"
                                "left out 36 checkpoint leaves the network lacks (aspp, cbam1, cbam2)")
    _, report = transfer.load_pretrained(squeeze, full, dont_load="pos_output", source="a.ckpt")
    assert report.summary().splitlines()[1:] == [
        "re-initialised 38: by pattern 2 (pos_output), absent from the checkpoint 36 (aspp, cbam1, cbam2)",
        "left out 0 checkpoint leaves the network lacks (-)"]
    convs = transfer.plan(TrainConfig(freeze=(".*/kernel",)), squeeze)  # no BatchNorm frozen, no thaw
    assert convs.summary() == ["frozen: 30 of 110 parameter leaves and the BatchNorms of none"]
    assert set(jax.tree_util.tree_leaves(convs.labels)) == {"trainable", "frozen"}
    assert (convs.thaw_epoch, convs.thaw_step) == (None, None) and not convs.thawed(5)
    thawing = transfer.plan(TrainConfig(freeze=("fire[2-3]",), unfreeze_after=2), squeeze)
    assert thawing.summary() == ["frozen: 24 of 110 parameter leaves and the BatchNorms of fire2, fire3 "
                                 "(until epoch 2)"]
    # nothing frozen: nothing thaws, whatever unfreeze_after says
    nothing = transfer.plan(TrainConfig(unfreeze_after=1), squeeze)
    assert (nothing.labels, nothing.thaw_epoch, nothing.thaw_step, nothing.frozen_bn) == (None, None, None, ())


def test_frozen_leaves_that_are_reinitialised_train_and_the_log_says_so():
    """With a checkpoint, a leaf that --reinit initialises afresh and --freeze selects trains (else it would keep
    random values all run); without one nothing is re-initialised and the freeze stands as asked."""
    ckpt, fresh = _random("squeezenet", 1), _random("squeezenet", 2)
    config = TrainConfig(freeze=("backbone",), reinit=("stem", "fire2", "head"))
    plan = transfer.plan(config, fresh, ckpt)
    note = "re-initialised and therefore trained although --freeze selects them: 24 leaves (fire2, stem)"
    assert plan.notes == (note,)
    assert set(jax.tree_util.tree_leaves({k: plan.labels[k] for k in ("stem", "fire2")})) == {"trainable"}
    assert set(jax.tree_util.tree_leaves({k: plan.labels[k] for k in BACKBONE - {"stem", "fire2"}})) == {"frozen"}
    assert plan.frozen_bn == ("fire3", "fire4", "fire5", "fire6", "fire7", "fire8", "fire9")
    assert plan.summary() == [plan.report.summary(),
                              "frozen: 84 of 110 parameter leaves and the BatchNorms of fire3, fire4, fire5, fire6, "
                              "fire7, fire8, fire9", note]
    assert plan.report.source == "the given variables"
    scratch = transfer.plan(config, fresh)
    assert scratch.notes == () and set(jax.tree_util.tree_leaves(scratch.labels["stem"])) == {"frozen"}
    assert "stem" in scratch.frozen_bn
    no_reinit = transfer.plan(TrainConfig(freeze=("backbone",)), fresh, ckpt)
    assert no_reinit.notes == () and "stem" in no_reinit.frozen_bn


def test_thawing_leaves_are_held_by_default_and_thaw_with_their_params():
    """`thawed` defaults to False, and the thawed optimiser sees the params (AdamW's weight decay needs them:
    the loop's thaw optimiser is AdamW when weight_decay > 0)."""
    params = {"a": jnp.ones(3), "b": jnp.full(3, 2.0)}
    labels = transfer.param_labels(params, "b", thaw=True)
    assert transfer.trainable_mask(labels) == {"a": True, "b": False}
    assert transfer.trainable_mask(labels, thawed=True) == {"a": True, "b": True}
    thaw_tx = optax.adamw(0.1, weight_decay=0.5)
    tx = transfer.masked_optimizer(optax.adam(0.1), labels, thaw_tx=thaw_tx)
    state = tx.init(params)
    grads = {"a": jnp.ones(3), "b": jnp.ones(3)}
    updates, state = tx.update(grads, state, params)
    np.testing.assert_array_equal(np.asarray(updates["b"]), 0.0)
    updates, _ = tx.update(grads, state, params, thawed=True)
    expected, _ = thaw_tx.update(grads["b"], thaw_tx.init(params["b"]), params["b"])
    np.testing.assert_allclose(np.asarray(updates["b"]), np.asarray(expected), rtol=1e-6)
    assert float(updates["b"][0]) == pytest.approx(-0.1 - 0.1 * 0.5 * 2.0, rel=1e-3)  # Adam's step + decay


def test_labels_and_loads_follow_the_path_rule_and_the_target_dtype():
    params = _random("squeezenet", 1)["params"]
    labels = transfer.param_labels(params, "params/stem")  # a pattern naming the collection
    assert set(jax.tree_util.tree_leaves(labels["stem"])) == {"frozen"}
    assert set(jax.tree_util.tree_leaves(labels["fire2"])) == {"trainable"}
    variables = models.abstract_variables(models.build("squeezenet"))
    assert transfer.frozen_batchnorm(variables, "fire9/squeeze") == ("fire9/squeeze/bn",)  # part of a module
    half = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float16), _random("squeezenet", 2))
    loaded, _ = transfer.load_pretrained(half, _random("squeezenet", 3))
    kernel = loaded["params"]["stem"]["conv"]["kernel"]
    assert kernel.dtype == jnp.float32  # the target's dtype
    np.testing.assert_array_equal(np.asarray(kernel), half["params"]["stem"]["conv"]["kernel"].astype(np.float32))
    depth, rgbd = _random("squeezenet", 1), _random("squeezenet", 2, in_channels=4)
    with pytest.raises(transfer.TransferError) as info:
        transfer.load_pretrained(depth, rgbd)
    assert str(info.value).startswith("the given variables: 'params/stem/conv/kernel' has shape")
    assert str(info.value).endswith("pattern (e.g. 'stem') to initialise it afresh")


def test_paths_spell_dict_keys_attributes_and_indices_by_name():
    import collections

    Pair = collections.namedtuple("Pair", "left right")
    tree = {"params": {"a": [np.zeros(1), np.ones(1)], "b": Pair(np.zeros(2), np.ones(2))}}
    flat = paths.flatten(tree)
    assert list(flat) == ["params/a/0", "params/a/1", "params/b/left", "params/b/right"]
    np.testing.assert_array_equal(flat["params/b/right"], np.ones(2))
    assert [paths.key_name(k) for k in ("plain", 7)] == ["plain", "7"]  # not a jax key: the key itself
