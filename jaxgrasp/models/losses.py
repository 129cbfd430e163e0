"""Training losses of the grasp networks, all in one place; pure and jit-friendly.

``grasp_loss(outputs, targets, kind)`` picks the terms from the outputs' keys:

- regression head (quality, cos, sin, width): the authors' / GG-CNN's sum of four per-map terms, each the
  mean over all pixels of the squared error (``kind='mse'``, default) or of torch's ``smooth_l1_loss`` with
  beta 1 (``kind='smooth_l1'``, GR-ConvNet's choice);
- classification head (quality, angle_logits, width): the quality and width terms as above plus a per-pixel
  softmax cross-entropy of ``angle_logits`` (19 classes) against the int ``angle_class`` target, where pixels
  outside every rectangle are class 0 (background). Every pixel weighs the same by default, so background
  dominates as quality's zeros do in the MSE.

``grasp_weight`` > 1 weighs the grasp pixels (target quality > 0; angle class > 0) that much more than the
background in the angle (cos, sin or class) and width terms, each then a weighted mean (quality stays an
unweighted mean). Why: the networks predict one value per 8x8 output block (three 2x2 poolings before the
heads), and with every pixel weighed the same a block that is partly background learns a width and an angle
pulled towards the background's zeros, so at small working sizes the grasp decoded at a quality peak comes
out too narrow and at a near-background angle. Weighting, rather than dropping, the background keeps those
terms from swamping the quality map, which the heads read from the same conv10 features. The authors' and
GG-CNN's loss is ``grasp_weight=1``.

Targets are keyed like ``jaxgrasp.grasp.render_grasp_maps`` and may be (B,H,W) or (B,H,W,1).
Returns ``(total, terms)`` with ``terms`` a dict of the named scalar terms that sum to ``total``.
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp
import optax

from jaxgrasp.grasp import plane

LOSS_KINDS = ("mse", "smooth_l1")


def _planes(pred: jax.Array, target: jax.Array, key: str) -> tuple[jax.Array, jax.Array]:
    """A (B,H,W[,1]) prediction and its target as (B,H,W) planes (``jaxgrasp.grasp.plane``)."""
    given = jnp.asarray(target, pred.dtype)
    pred_plane, target_plane = plane(pred, 3), plane(given, 3)
    if target_plane.shape != pred_plane.shape:
        raise ValueError(f"target {key!r} has shape {tuple(given.shape)}, the prediction {tuple(pred.shape)} "
                         f"(targets may be (B,H,W) or (B,H,W,1))")
    return pred_plane, target_plane


def regression_term(pred: jax.Array, target: jax.Array, kind: str = "mse", weights: jax.Array | None = None
                    ) -> jax.Array:
    """Mean of the squared error or of smooth-L1 (beta 1, torch's default), or its ``weights``-weighted mean."""
    diff = pred - target
    if kind == "mse":
        err = jnp.square(diff)
    elif kind == "smooth_l1":
        absd = jnp.abs(diff)
        err = jnp.where(absd < 1.0, 0.5 * jnp.square(diff), absd - 0.5)
    else:
        raise ValueError(f"loss kind must be one of {LOSS_KINDS}, got {kind!r}")
    if weights is None:
        return jnp.mean(err)
    weights = jnp.broadcast_to(weights.astype(err.dtype), err.shape)
    return jnp.sum(err * weights) / jnp.maximum(jnp.sum(weights), 1e-12)


def angle_class_term(logits: jax.Array, classes: jax.Array, grasp_weight: float = 1.0) -> jax.Array:
    """Per-pixel softmax cross-entropy, weighted mean over pixels (class > 0 pixels weigh ``grasp_weight``)."""
    classes = plane(jnp.asarray(classes), logits.ndim - 1)
    if classes.shape != logits.shape[:-1]:
        raise ValueError(f"target 'angle_class' has shape {tuple(classes.shape)}, expected {tuple(logits.shape[:-1])} "
                         f"(or with a trailing 1) for logits {tuple(logits.shape)}")
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, classes.astype(jnp.int32))
    weights = jnp.where(classes == 0, jnp.ones((), ce.dtype), jnp.asarray(grasp_weight, ce.dtype))
    return jnp.sum(ce * weights) / jnp.maximum(jnp.sum(weights), 1e-12)


def grasp_loss(outputs: Mapping[str, jax.Array], targets: Mapping[str, jax.Array], kind: str = "mse",
               grasp_weight: float = 1.0) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Total loss and its named terms for either head (see the module docstring)."""
    if kind not in LOSS_KINDS:
        raise ValueError(f"loss kind must be one of {LOSS_KINDS}, got {kind!r}")
    if not grasp_weight > 0:
        raise ValueError(f"grasp_weight must be > 0, got {grasp_weight!r}")
    weights = None
    if grasp_weight != 1.0:
        if "quality" not in targets or "quality" not in outputs:
            raise KeyError("grasp_weight needs the 'quality' target and output")
        grasp = _planes(outputs["quality"], targets["quality"], "quality")[1] > 0
        weights = jnp.where(grasp, jnp.float32(grasp_weight), jnp.float32(1.0))
    classification = "angle_logits" in outputs
    names = ("quality", "angle", "width") if classification else ("quality", "cos", "sin", "width")
    terms = {}
    for key in names:
        if key == "angle":
            if "angle_class" not in targets:
                raise KeyError(f"the classification head needs target 'angle_class'; targets hold {sorted(targets)}")
            terms[key] = angle_class_term(outputs["angle_logits"], targets["angle_class"], grasp_weight)
            continue
        if key not in outputs:
            raise KeyError(f"outputs lack {key!r}; they hold {sorted(outputs)}")
        if key not in targets:
            raise KeyError(f"targets lack {key!r}; they hold {sorted(targets)}")
        weighted = weights if key in ("cos", "sin", "width") else None
        terms[key] = regression_term(*_planes(outputs[key], targets[key], key), kind, weighted)
    total = sum(terms.values())
    return total, terms
