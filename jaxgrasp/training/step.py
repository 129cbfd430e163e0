"""The pure, jit-compiled train and eval steps, data parallel over a `data` mesh axis.

Batches are sharded over the mesh's `data` axis and the state is replicated, so the same code runs on one
CPU, several host devices (`--xla_force_host_platform_device_count`) or several GPUs. BatchNorm statistics
are computed over the global batch (XLA inserts the cross-device reductions), so the multi-device step
equals the single-device one up to float reassociation.
"""

from __future__ import annotations

from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh

from jaxgrasp.grasp import MAP_KEYS
from jaxgrasp.models.losses import grasp_loss
from jaxgrasp.training.state import TrainState, batch_sharded, replicated

STEP_KEYS = ("image",) + MAP_KEYS  # what a step reads of a batch: the input and the target maps


def _targets(batch: dict) -> dict:
    return {k: batch[k] for k in MAP_KEYS if k in batch}


def make_train_step(model: nn.Module, tx: optax.GradientTransformation, mesh: Mesh, *,
                    loss: Callable = grasp_loss, trainable: Any = None
                    ) -> Callable[[TrainState, dict], tuple[TrainState, dict]]:
    """`train_step(state, batch) -> (state, metrics)`, jitted with the state buffers donated.

    `loss(outputs, targets) -> (total, terms)`: `grasp_loss` with its options bound (`TrainConfig.loss_fn`).

    `trainable` (optional, static): a tree of Python bools shaped like the params. False leaves are frozen:
    their gradients are replaced by zeros before `tx` (so XLA drops the backward pass that only they need),
    they are returned as they came in, bit for bit, and `grad_norm` covers the trainable leaves only. Pair it
    with an optimiser that gives them zero updates (`jaxgrasp.transfer.masked_optimizer`) and a model whose
    `frozen_bn` covers their BatchNorms (`jaxgrasp.transfer.frozen_batchnorm`), which the model, a static
    part of this closure, applies.
    """

    def keep(tree_new, tree_old):
        if trainable is None:
            return tree_new
        return jax.tree_util.tree_map(lambda new, old, t: new if t else old, tree_new, tree_old, trainable)

    def train_step(state: TrainState, batch: dict) -> tuple[TrainState, dict]:
        def loss_fn(params):
            outputs, updates = model.apply({"params": params, "batch_stats": state.batch_stats},
                                           batch["image"], train=True, mutable=["batch_stats"])
            total, terms = loss(outputs, _targets(batch))
            return total, (terms, updates["batch_stats"])

        (loss_value, (terms, batch_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        if trainable is not None:
            grads = keep(grads, jax.tree_util.tree_map(jnp.zeros_like, grads))
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = keep(optax.apply_updates(state.params, updates), state.params)
        new_state = state.replace(params=params, batch_stats=batch_stats, opt_state=opt_state,
                                  step=state.step + 1, rng=jax.random.fold_in(state.rng, state.step))
        metrics = {"loss": loss_value, **{f"loss_{k}": v for k, v in terms.items()},
                   "grad_norm": optax.tree.norm(grads)}
        return new_state, metrics

    rep, data = replicated(mesh), batch_sharded(mesh)
    return jax.jit(train_step, in_shardings=(rep, data), out_shardings=(rep, rep), donate_argnums=0)


def make_eval_step(model: nn.Module, mesh: Mesh, *, loss: Callable = grasp_loss) -> Callable[[dict, dict], tuple[dict, dict]]:
    """`eval_step(variables, batch) -> (maps, losses)`: the inference forward plus the same loss terms."""

    def eval_step(variables: dict, batch: dict):
        outputs = model.apply(variables, batch["image"], train=False)
        total, terms = loss(outputs, _targets(batch))
        maps = {k: (v[..., 0] if v.shape[-1] == 1 else v) for k, v in outputs.items()}
        return maps, {"loss": total, **{f"loss_{k}": v for k, v in terms.items()}}

    rep, data = replicated(mesh), batch_sharded(mesh)
    return jax.jit(eval_step, in_shardings=(rep, data), out_shardings=(data, rep))


def put_batch(batch: dict, mesh: Mesh, keys=STEP_KEYS) -> dict:
    """Send the array fields a step reads to the devices, split along the batch axis.

    `batch` is this process's share of the global batch (all of it on one host), so the same call serves a
    multi-host run once each process loads its own shard.
    """
    sharding = batch_sharded(mesh)
    return {k: jax.make_array_from_process_local_data(sharding, np.asarray(batch[k])) for k in keys if k in batch}


def put_replicated(tree, mesh: Mesh):
    return jax.device_put(tree, replicated(mesh))
