"""jaxgrasp.models.losses: the authors' four MSE terms, smooth-L1, the class head's cross-entropy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgrasp.models.losses import angle_class_term, grasp_loss, regression_term

B, H, W = 2, 5, 6
KEYS = ("quality", "cos", "sin", "width")


def _maps(seed, keys=KEYS, trailing=True):
    rng = np.random.default_rng(seed)
    shape = (B, H, W, 1) if trailing else (B, H, W)
    return {k: jnp.asarray(rng.normal(size=shape), jnp.float32) for k in keys}


def _class_outputs(seed):
    rng = np.random.default_rng(seed)
    out = _maps(seed, ("quality", "width"))
    out["angle_logits"] = jnp.asarray(rng.normal(size=(B, H, W, 19)), jnp.float32)
    return out


def _class_targets(seed, trailing=False):
    rng = np.random.default_rng(seed + 100)
    t = _maps(seed + 100, ("quality", "width"), trailing=trailing)
    classes = rng.integers(0, 19, size=(B, H, W))
    classes[0, :2] = 0
    t["angle_class"] = jnp.asarray(classes[..., None] if trailing else classes, jnp.int32)
    return t


def test_mse_is_the_sum_of_four_mean_squared_errors():
    out, tgt = _maps(0), _maps(1)
    total, terms = grasp_loss(out, tgt)
    assert list(terms) == list(KEYS)
    for k in KEYS:
        np.testing.assert_allclose(terms[k], np.mean((np.asarray(out[k]) - np.asarray(tgt[k])) ** 2), rtol=1e-6)
    np.testing.assert_allclose(total, sum(float(v) for v in terms.values()), rtol=1e-6)


def test_targets_with_or_without_the_trailing_axis_agree():
    out = _maps(0)
    with_axis = _maps(1)
    without = {k: v[..., 0] for k, v in with_axis.items()}
    for kind in ("mse", "smooth_l1"):
        assert float(grasp_loss(out, with_axis, kind)[0]) == float(grasp_loss(out, without, kind)[0])


def test_perfect_prediction_costs_nothing():
    out = _maps(3)
    total, terms = grasp_loss(out, {k: v[..., 0] for k, v in out.items()}, "smooth_l1")
    assert float(total) == 0.0 and all(float(v) == 0.0 for v in terms.values())


def test_smooth_l1_is_quadratic_below_one_and_linear_above():
    pred = jnp.array([0.0, 0.0, 0.0, 0.0])
    target = jnp.array([0.5, -0.5, 3.0, -2.0])
    expected = np.mean([0.125, 0.125, 2.5, 1.5])
    np.testing.assert_allclose(regression_term(pred, target, "smooth_l1"), expected, rtol=1e-6)


def test_smooth_l1_matches_torch():
    torch = pytest.importorskip("torch")
    out, tgt = _maps(4), _maps(5)
    got = float(regression_term(out["cos"] * 2, tgt["cos"], "smooth_l1"))
    ref = float(torch.nn.functional.smooth_l1_loss(torch.tensor(np.asarray(out["cos"] * 2)),
                                                   torch.tensor(np.asarray(tgt["cos"]))))
    assert got == pytest.approx(ref, rel=1e-6)


def test_class_head_loss_is_quality_angle_width_with_cross_entropy():
    out, tgt = _class_outputs(6), _class_targets(6)
    total, terms = grasp_loss(out, tgt)
    assert list(terms) == ["quality", "angle", "width"]
    logits = np.asarray(out["angle_logits"], np.float64)
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    classes = np.asarray(tgt["angle_class"])
    ce = -np.take_along_axis(logp, classes[..., None], -1)[..., 0]
    np.testing.assert_allclose(terms["angle"], ce.mean(), rtol=1e-5)
    np.testing.assert_allclose(total, sum(float(v) for v in terms.values()), rtol=1e-6)
    # (B,H,W,1) class targets give the same
    assert float(grasp_loss(out, _class_targets(6, trailing=True))[0]) == pytest.approx(float(total), rel=1e-6)


def test_grasp_weight_scales_angle_class_pixels():
    out, tgt = _class_outputs(7), _class_targets(7)
    classes = np.asarray(tgt["angle_class"])
    logits = np.asarray(out["angle_logits"], np.float64)
    logp = logits - np.log(np.exp(logits).sum(-1, keepdims=True))
    ce = -np.take_along_axis(logp, classes[..., None], -1)[..., 0]
    fg = classes != 0
    np.testing.assert_allclose(angle_class_term(out["angle_logits"], tgt["angle_class"], 1e9), ce[fg].mean(), rtol=1e-5)
    weights = np.where(fg, 4.0, 1.0)
    np.testing.assert_allclose(angle_class_term(out["angle_logits"], tgt["angle_class"], 4.0),
                               (ce * weights).sum() / weights.sum(), rtol=1e-5)
    total, terms = grasp_loss(out, tgt, grasp_weight=4.0)
    np.testing.assert_allclose(terms["angle"], (ce * weights).sum() / weights.sum(), rtol=1e-5)


def test_losses_jit_and_differentiate():
    out, tgt = _class_outputs(8), _class_targets(8)

    @jax.jit
    def loss(o):
        return grasp_loss(o, tgt, "smooth_l1")[0]

    grads = jax.grad(loss)(out)
    assert set(grads) == set(out)
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads.values())
    assert float(jnp.abs(grads["angle_logits"]).sum()) > 0
    regression = jax.jit(lambda o, t: grasp_loss(o, t)[0])(_maps(0), _maps(1, trailing=False))
    assert np.isfinite(float(regression))


@pytest.mark.parametrize("outputs,targets,kind,error,message", [
    (_maps(0), _maps(1), "l2", ValueError, "loss kind must be one of"),
    (_maps(0), _maps(1, ("quality", "cos", "sin")), "mse", KeyError, "targets lack 'width'"),
    (_maps(0, ("quality", "cos", "width")), _maps(1), "mse", KeyError, "outputs lack 'sin'"),
    (_class_outputs(0), _maps(1, ("quality", "width")), "mse", KeyError, "needs target 'angle_class'"),
])
def test_missing_keys_and_bad_kinds_are_named(outputs, targets, kind, error, message):
    with pytest.raises(error, match=message):
        grasp_loss(outputs, targets, kind)


def test_mis_shaped_target_is_named():
    tgt = _maps(1)
    tgt["width"] = tgt["width"][:, :4]
    with pytest.raises(ValueError, match=r"target 'width' has shape \(2, 4, 6, 1\)"):
        grasp_loss(_maps(0), tgt)



def test_grasp_weight_weighs_grasp_pixels_in_angle_and_width_terms_only():
    out, tgt = _maps(0), _maps(1)
    quality = np.zeros((B, H, W, 1), np.float32)
    quality[0, 1:3, 2:4] = 1.0  # 4 grasp pixels in image 0, none in image 1
    tgt["quality"] = jnp.asarray(quality)
    total, terms = grasp_loss(out, tgt, grasp_weight=10.0)
    weights = np.where(quality > 0, 10.0, 1.0)
    for k in ("cos", "sin", "width"):
        err = np.square(np.asarray(out[k]) - np.asarray(tgt[k]))
        assert float(terms[k]) == pytest.approx(float((err * weights).sum() / weights.sum()), rel=1e-5)
    assert float(terms["quality"]) == pytest.approx(float(np.mean(np.square(np.asarray(out["quality"]) - quality))))
    assert float(total) == pytest.approx(sum(float(v) for v in terms.values()), rel=1e-6)
    # weight 1 is the authors' plain mean
    plain = grasp_loss(out, tgt)[1]
    assert all(float(grasp_loss(out, tgt, grasp_weight=1.0)[1][k]) == float(plain[k]) for k in KEYS)
    assert float(terms["cos"]) != pytest.approx(float(plain["cos"]))


def test_grasp_weight_must_be_positive():
    with pytest.raises(ValueError, match="grasp_weight must be > 0"):
        grasp_loss(_maps(0), _maps(1), grasp_weight=0.0)
