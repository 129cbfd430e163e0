"""The training state as one pytree, and the mesh it lives on.

Everything a step reads or writes is in `TrainState`, so `train_step` is a pure function of
(state, batch) and a checkpoint is this tree saved whole.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"


@flax.struct.dataclass
class TrainState:
    params: Any
    batch_stats: Any
    opt_state: Any
    step: jax.Array
    epoch: jax.Array
    rng: jax.Array

    @property
    def variables(self) -> dict:
        return {"params": self.params, "batch_stats": self.batch_stats}

    def train_items(self) -> dict:
        """What a checkpoint needs beyond the variables to resume training exactly."""
        return {"opt_state": self.opt_state, "step": self.step, "epoch": self.epoch,
                "rng": jax.random.key_data(self.rng)}

    def with_train_items(self, items: dict) -> "TrainState":
        return self.replace(opt_state=items["opt_state"], step=items["step"], epoch=items["epoch"],
                            rng=jax.random.wrap_key_data(items["rng"]))


def create_state(variables: dict, tx: optax.GradientTransformation, seed: int) -> TrainState:
    params = variables["params"]
    return TrainState(
        params=params,
        batch_stats=variables.get("batch_stats", {}),
        opt_state=tx.init(params),
        step=jax.numpy.zeros((), jax.numpy.int32),
        epoch=jax.numpy.zeros((), jax.numpy.int32),
        rng=jax.random.key(seed),
    )


def make_mesh(num_devices: int | None = None, batch_size: int | None = None) -> Mesh:
    """A 1-D mesh over the first `num_devices` local devices, axis name `data`. By default all of them, or
    with `batch_size` the most that split it evenly (`devices_for_batch`). In a run of several processes:
    all devices of all processes (in process order), which `batch_size` must be a multiple of."""
    devices = jax.devices()
    if jax.process_count() > 1:  # every process's devices, or some process would have no rows to feed
        if num_devices not in (None, len(devices)) or (batch_size is not None and batch_size % len(devices)):
            raise ValueError(f"a run of {jax.process_count()} processes uses all {len(devices)} devices: "
                             f"--num-devices {num_devices} and --batch-size {batch_size} must fit that")
        return Mesh(np.asarray(devices), (DATA_AXIS,))
    if num_devices is None and batch_size is not None:
        num_devices = devices_for_batch(batch_size, len(devices))
    if num_devices is not None:
        if num_devices > len(devices):
            raise ValueError(f"asked for {num_devices} devices, {len(devices)} available: {devices}")
        devices = devices[:num_devices]
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def devices_for_batch(batch_size: int, available: int) -> int:
    """The most devices, at most `available`, that split `batch_size` evenly (the mesh when --num-devices
    is not given; e.g. batch 4 on 3 host devices uses 2). Host devices too, at every input size: on the
    2-core machine two host devices trained the recipe's network 1.32x (128 px), 1.36x (224 px) and 1.33x
    (300 px) faster than one (batch 8, benchmarks/README.md, "Layout")."""
    return max(n for n in range(1, max(1, available) + 1) if batch_size % n == 0)


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def batch_sharded(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))
