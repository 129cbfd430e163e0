"""The pure, jit-compiled train and eval steps, data parallel over a `data` mesh axis.

Batches are sharded over the mesh's `data` axis and the state is replicated, so the same code runs on one
CPU, several host devices (`--xla_force_host_platform_device_count`) or several GPUs. BatchNorm statistics
are computed over the global batch (XLA inserts the cross-device reductions), so the multi-device step
equals the single-device one up to float reassociation.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import flax.linen as nn
import jax
import numpy as np
import optax
from jax.sharding import Mesh

from jaxgrasp.grasp import MAP_KEYS, plane
from jaxgrasp.models.losses import grasp_loss
from jaxgrasp.training.state import TrainState, batch_sharded, replicated

STEP_KEYS = ("image",) + MAP_KEYS  # what a step reads of a batch: the input and the target maps


def _targets(batch: dict) -> dict:
    return {k: batch[k] for k in MAP_KEYS if k in batch}


def make_train_step(model: nn.Module, tx: optax.GradientTransformation, mesh: Mesh, *,
                    loss: Callable = grasp_loss, trainable: Any = None, update_args: Mapping[str, Any] | None = None
                    ) -> Callable[[TrainState, dict], tuple[TrainState, dict]]:
    """`train_step(state, batch) -> (state, metrics)`, jitted with the state buffers donated.

    `loss(outputs, targets) -> (total, terms)`: `grasp_loss` with its options bound (`TrainConfig.loss_fn`).

    Freezing is the optimiser's business (`jaxgrasp.transfer.masked_optimizer` gives frozen parameters exact
    zero updates, so they come back bit for bit, and XLA drops the gradients nothing reads) and the model's
    (`frozen_bn`, a static part of this closure). `trainable` (optional, static: a tree of Python bools
    shaped like the params) only restricts the reported `grad_norm` to the leaves that train.
    `update_args`: static keyword arguments of `tx.update` (the transfer optimiser's `thawed`); optimisers
    that take none ignore them.
    """
    tx = optax.with_extra_args_support(tx)
    update_args = dict(update_args or {})

    def train_step(state: TrainState, batch: dict) -> tuple[TrainState, dict]:
        def loss_fn(params):
            outputs, updates = model.apply({"params": params, "batch_stats": state.batch_stats},
                                           batch["image"], train=True, mutable=["batch_stats"])
            total, terms = loss(outputs, _targets(batch))
            return total, (terms, updates["batch_stats"])

        (loss_value, (terms, batch_stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = tx.update(grads, state.opt_state, state.params, **update_args)
        new_state = state.replace(params=optax.apply_updates(state.params, updates), batch_stats=batch_stats,
                                  opt_state=opt_state, step=state.step + 1,
                                  rng=jax.random.fold_in(state.rng, state.step))
        trained = grads if trainable is None else [
            g for g, t in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(trainable)) if t]
        metrics = {"loss": loss_value, **{f"loss_{k}": v for k, v in terms.items()},
                   "grad_norm": optax.tree.norm(trained)}
        return new_state, metrics

    rep, data = replicated(mesh), batch_sharded(mesh)
    return jax.jit(train_step, in_shardings=(rep, data), out_shardings=(rep, rep), donate_argnums=0)


def make_eval_step(model: nn.Module, mesh: Mesh, *, loss: Callable = grasp_loss
                   ) -> Callable[[dict, dict], tuple[dict, dict]]:
    """`eval_step(variables, batch) -> (maps, losses)`: the inference forward plus the same loss terms, per
    image ((B,) arrays), so that the caller averages them over the valid rows only (`evaluate`: the padding
    rows of a last partial batch and the rows of bad samples carry `valid` False and must not count)."""

    def one_image(outputs: dict, targets: dict):
        total, terms = loss(*(jax.tree_util.tree_map(lambda x: x[None], t) for t in (outputs, targets)))
        return {"loss": total, **{f"loss_{k}": v for k, v in terms.items()}}

    def eval_step(variables: dict, batch: dict):
        outputs = model.apply(variables, batch["image"], train=False)
        maps = {k: plane(v, batch["image"].ndim - 1) for k, v in outputs.items()}
        return maps, jax.vmap(one_image)(outputs, _targets(batch))

    data = batch_sharded(mesh)
    return jax.jit(eval_step, in_shardings=(replicated(mesh), data), out_shardings=(data, data))


def put_batch(batch: dict, mesh: Mesh, keys=STEP_KEYS) -> dict:
    """Send the array fields a step reads to the devices, split along the batch axis.

    `batch` is this process's share of the global batch (all of it on one host), so the same call serves a
    multi-host run once each process loads its own shard.
    """
    sharding = batch_sharded(mesh)
    return {k: jax.make_array_from_process_local_data(sharding, np.asarray(batch[k])) for k in keys if k in batch}


def put_replicated(tree, mesh: Mesh):
    """`tree` (the same on every process) replicated over the mesh's devices. With several processes
    `device_put` refuses devices this process cannot address: each process then supplies its copies."""
    sharding = replicated(mesh)
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def put(x):
        if isinstance(x, jax.Array) and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(put(jax.random.key_data(x)), impl=jax.random.key_impl(x))
        value = np.asarray(x)
        return jax.make_array_from_callback(value.shape, sharding, lambda index: value[index])

    return jax.tree_util.tree_map(put, tree)
