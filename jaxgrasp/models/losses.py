"""Training losses of the grasp networks, all in one place; pure and jit-friendly.

``grasp_loss(outputs, targets, kind)`` picks the terms from the outputs' keys:

- regression head (quality, cos, sin, width): the authors' / GG-CNN's sum of four per-map terms, each the
  mean over all pixels of the squared error (``kind='mse'``, default) or of torch's ``smooth_l1_loss`` with
  beta 1 (``kind='smooth_l1'``, GR-ConvNet's choice);
- classification head (quality, angle_logits, width): the quality and width terms as above plus a per-pixel
  softmax cross-entropy of ``angle_logits`` (19 classes) against the int ``angle_class`` target, where pixels
  outside every rectangle are class 0 (background). Every pixel weighs the same by default, so background
  dominates as quality's zeros do in the MSE; ``background_weight`` scales class-0 pixels and the term is
  normalised by the sum of the weights (a weighted mean).

Targets are keyed like ``jaxgrasp.grasp.render_grasp_maps`` and may be (B,H,W) or (B,H,W,1).
Returns ``(total, terms)`` with ``terms`` a dict of the named scalar terms that sum to ``total``.
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp
import optax

LOSS_KINDS = ("mse", "smooth_l1")


def _like(target: jax.Array, pred: jax.Array, key: str) -> jax.Array:
    """``target`` as (B,H,W,1) to match a (B,H,W,1) prediction."""
    target = jnp.asarray(target, pred.dtype)
    if target.ndim == pred.ndim - 1:
        target = target[..., None]
    if target.shape != pred.shape:
        raise ValueError(f"target {key!r} has shape {tuple(target.shape)}, the prediction {tuple(pred.shape)} "
                         f"(targets may be (B,H,W) or (B,H,W,1))")
    return target


def regression_term(pred: jax.Array, target: jax.Array, kind: str = "mse") -> jax.Array:
    """Mean over all elements of the squared error or of smooth-L1 (beta 1, torch's default)."""
    diff = pred - target
    if kind == "mse":
        return jnp.mean(jnp.square(diff))
    if kind == "smooth_l1":
        absd = jnp.abs(diff)
        return jnp.mean(jnp.where(absd < 1.0, 0.5 * jnp.square(diff), absd - 0.5))
    raise ValueError(f"loss kind must be one of {LOSS_KINDS}, got {kind!r}")


def angle_class_term(logits: jax.Array, classes: jax.Array, background_weight: float = 1.0) -> jax.Array:
    """Per-pixel softmax cross-entropy, weighted mean over pixels (class 0 pixels weigh ``background_weight``)."""
    classes = jnp.asarray(classes)
    if classes.ndim == logits.ndim:  # (B,H,W,1)
        classes = classes[..., 0]
    if classes.shape != logits.shape[:-1]:
        raise ValueError(f"target 'angle_class' has shape {tuple(classes.shape)}, expected {tuple(logits.shape[:-1])} "
                         f"(or with a trailing 1) for logits {tuple(logits.shape)}")
    ce = optax.softmax_cross_entropy_with_integer_labels(logits, classes.astype(jnp.int32))
    weights = jnp.where(classes == 0, jnp.asarray(background_weight, ce.dtype), jnp.ones((), ce.dtype))
    return jnp.sum(ce * weights) / jnp.maximum(jnp.sum(weights), 1e-12)


def grasp_loss(outputs: Mapping[str, jax.Array], targets: Mapping[str, jax.Array], kind: str = "mse",
               background_weight: float = 1.0) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Total loss and its named terms for either head (see the module docstring)."""
    if kind not in LOSS_KINDS:
        raise ValueError(f"loss kind must be one of {LOSS_KINDS}, got {kind!r}")
    classification = "angle_logits" in outputs
    names = ("quality", "angle", "width") if classification else ("quality", "cos", "sin", "width")
    terms = {}
    for key in names:
        if key == "angle":
            if "angle_class" not in targets:
                raise KeyError(f"the classification head needs target 'angle_class'; targets hold {sorted(targets)}")
            terms[key] = angle_class_term(outputs["angle_logits"], targets["angle_class"], background_weight)
            continue
        if key not in outputs:
            raise KeyError(f"outputs lack {key!r}; they hold {sorted(outputs)}")
        if key not in targets:
            raise KeyError(f"targets lack {key!r}; they hold {sorted(targets)}")
        terms[key] = regression_term(outputs[key], _like(targets[key], outputs[key], key), kind)
    total = sum(terms.values())
    return total, terms
