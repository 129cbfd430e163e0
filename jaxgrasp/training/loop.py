"""The one training loop, `fit(config)`: what `train.pretrain` and `train.finetune` call.

It follows flax's examples/imagenet `train_and_evaluate`: setup (data, mesh, network, the transfer plan,
optimiser and state, checkpoints and logs, resuming), then per epoch the jit train steps, the evaluation and
the save. Everything a run produces goes under `config.ckpt_dir` (checkpoints) and `config.log_dir`
(metrics.jsonl, TensorBoard events, curves.png, split.json).

Transfer (`config.init`, `freeze`, `reinit`, `unfreeze_after`) is one call, `jaxgrasp.transfer.plan`: the
variables start as a fresh init with the `--init` checkpoint's leaves loaded (except `--reinit`), frozen
parameters get zero updates from the optimiser's mask, and their BatchNorms run on running statistics through
the network's static `frozen_bn`. From epoch `unfreeze_after` the loop compiles the same step again for the
network without frozen BatchNorms and with the optimiser's `thawed` flag set, which trains the frozen
parameters from a fresh optimiser state. That state is part of the one optimiser's state tree from the first
step, so `--resume` restores it as is on either side of the thaw.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
from dataclasses import dataclass

import jax
import numpy as np

from jaxgrasp import models, transfer
from jaxgrasp.checkpoint import Checkpoint, CheckpointStore, latest_step, read_checkpoint, set_aside
from jaxgrasp.data.config import PipelineConfig
from jaxgrasp.data.pipeline import make_loader
from jaxgrasp.decode import decode_distance
from jaxgrasp.frames import input_spec_from_config
from jaxgrasp.training import distributed
from jaxgrasp.training.config import TrainConfig
from jaxgrasp.training.data import dataset_and_split
from jaxgrasp.training.evaluate import evaluate
from jaxgrasp.training.logs import MetricsLog
from jaxgrasp.training.optim import learning_rate, make_optimizer
from jaxgrasp.training.state import TrainState, batch_sharded, create_state, make_mesh
from jaxgrasp.training.step import make_eval_step, make_train_step, put_batch, put_replicated


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


@dataclass
class RunResult:
    ckpt_dir: pathlib.Path
    log_dir: pathlib.Path
    curves: pathlib.Path
    best_step: int | None
    metrics: dict  # the last epoch's row
    best_accuracy: float
    seconds: float
    train_images_per_s: float
    state: TrainState


def build_model(config: TrainConfig, init_network: dict | None = None) -> models.GraspSqueezeNet:
    """The run's network: `config.network` with `config`'s input channels, head and head width. When
    `init_network` (the `--init` checkpoint's network) has the same name, its other options (head width,
    CBAM reduction, ASPP rates, placement and width) are kept, so the pretrained leaves fit."""
    if init_network is not None and init_network["name"] == config.network:
        options = {"head_features": models.CONV10_FEATURES,  # networks recorded before the option existed
                   **dict(init_network.get("options", {})), "in_channels": config.in_channels, "head": config.head}
        return models.build(config.network, **options)
    return models.build(config.network, in_channels=config.in_channels, head=config.head,
                        head_features=config.head_features)


def fit(config: TrainConfig, *, say=print, init: Checkpoint | None = None) -> RunResult:
    """Train per `config`; returns where everything went and the final metrics.

    `init`: the `config.init` checkpoint when the caller has read it already (`train.finetune` reads it for
    its defaults), so that a run opens it once.

    In a run of several processes (`jaxgrasp.training.distributed`) every process calls `fit` with the same
    config; only process 0 prints (`say`), writes logs and figures; all take part in the checkpoint saves."""
    config.validate()
    start = time.perf_counter()
    main = distributed.is_main()
    say = say if main else _silent

    # -- setup: data, devices, network, transfer, optimiser, checkpoints, logs
    reader, split = dataset_and_split(config, say=say)
    train_idx, val_idx = split.indices(reader, "train"), split.indices(reader, "val")
    mesh = make_mesh(config.num_devices, batch_size=config.batch_size, input_size=config.input_size)
    if config.batch_size % mesh.devices.size:
        raise ValueError(f"--batch-size {config.batch_size} does not split over {mesh.devices.size} devices")
    resuming = config.resume and latest_step(config.ckpt_dir) is not None
    distributed.barrier("fit: checkpoints looked up")
    if not resuming and main:
        for old, new in set_aside(config.ckpt_dir, config.log_dir):
            say(f"{old} held an earlier run: moved it to {new} (--resume continues a run instead)")
    distributed.barrier("fit: earlier run set aside")
    if config.init and init is None:
        init = read_checkpoint(config.init, variables=not resuming)  # a resumed run restores its own
    model = build_model(config, init.network if init else None)
    fresh = models.init_variables(model, jax.random.key(config.seed), (config.input_size, config.input_size))
    plan = transfer.plan(config, fresh, init.variables if init and not resuming else None, source=str(config.init))
    for line in plan.summary():
        say(line)
    total_steps = config.epochs * config.batches_per_epoch
    tx = make_optimizer(config, total_steps, plan.labels, thaw_step=plan.thaw_step)
    state = create_state(plan.variables, tx, config.seed)

    store = CheckpointStore(config.ckpt_dir, keep_best=config.keep_best)
    log = MetricsLog(config.log_dir, resume=config.resume, writes=main)
    if main:
        split.save(config.log_dir / "split.json")
    shard_index, shard_count = distributed.process_shard(batch_sharded(mesh), config.batch_size)
    data = PipelineConfig.from_train(config, shard_index=shard_index, shard_count=shard_count)
    train_iter = iter(make_loader(reader, train_idx, data, train=True))
    val_loader = make_loader(reader, val_idx, data, train=False)
    first_epoch = 0
    if resuming:
        state, first_epoch = _resume(store, state, train_iter, say)
    state = put_replicated(state, mesh)

    train_steps: dict[bool, object] = {}

    def train_step_for(epoch: int):
        """The jit step of `epoch`: while the freeze lasts the network with frozen BatchNorms, then the plain
        one; each compiled once. The optimiser is the same throughout."""
        thawed = plan.thawed(epoch)
        if thawed not in train_steps:
            net = model if thawed else model.clone(frozen_bn=plan.frozen_bn)
            train_steps[thawed] = make_train_step(net, tx, mesh, loss=config.loss_fn(),
                                                  trainable=plan.trainable(epoch), update_args={"thawed": thawed})
            if thawed and plan.labels is not None:
                say(f"epoch {epoch + 1}: the frozen parameters and BatchNorms train from now on")
        return train_steps[thawed]

    eval_step = make_eval_step(model, mesh, loss=config.loss_fn())
    network = models.describe(model)
    input_spec, _ = input_spec_from_config(dataclasses.asdict(config), getattr(reader, "frame_scale", 1.0))
    min_distance = decode_distance(config.input_size, config.crop_size)
    origin = f" from {config.init}" if config.init else ""
    say(f"training {config.network}{origin} on {len(train_idx)} samples, validating on {len(val_idx)} "
        f"({config.dataset}, {config.input_size}px, {mesh.devices.size} device(s){_processes()}); checkpoints -> "
        f"{config.ckpt_dir}")

    # -- epochs: train steps, evaluation, save
    row: dict = {}
    train_seconds, train_images = 0.0, 0
    try:
        for epoch in range(first_epoch, config.epochs):
            epoch_start = time.perf_counter()
            state, losses = _train_epoch(train_step_for(epoch), state, train_iter, mesh, config, epoch, store)
            epoch_seconds = time.perf_counter() - epoch_start
            if epoch > first_epoch or first_epoch == config.epochs - 1:  # the first epoch includes compilation
                train_seconds += epoch_seconds
                train_images += config.batches_per_epoch * config.batch_size
            val_metrics, _ = evaluate(eval_step, state.variables, val_loader, lambda b: put_batch(b, mesh),
                                      top_k=config.top_k, max_batches=config.val_batches, min_distance=min_distance,
                                      iou_threshold=config.iou_threshold)
            state = state.replace(epoch=state.epoch + 1)
            row = {"epoch": epoch + 1, "step": int(state.step), "train_loss": float(np.mean(losses)),
                   **val_metrics, "epoch_seconds": epoch_seconds,
                   "lr": learning_rate(config, total_steps, int(state.step))}
            log.write(row)
            store.save(int(state.step), variables=distributed.to_host(state.variables), network=network,
                       train=distributed.to_host(state.train_items()), config=dataclasses.asdict(config),
                       data={"train_iterator": train_iter.get_state()}, input=input_spec.to_dict(),
                       metrics={"val_accuracy": val_metrics["val_accuracy"]})
            say(f"epoch {epoch + 1}/{config.epochs}: train loss {row['train_loss']:.4f}, "
                f"val loss {row['val_loss']:.4f}, val accuracy {row['val_accuracy']:.3f} "
                f"(top-{config.top_k} {row[f'val_top{config.top_k}_accuracy']:.3f})")
    finally:
        store.close()
        log.close()
        train_iter.close()
    curves = log.plot(title=f"{config.network} on {config.dataset}")
    best = max((r["val_accuracy"] for r in log.rows), default=float("nan"))
    return RunResult(ckpt_dir=config.ckpt_dir, log_dir=config.log_dir, curves=curves, best_step=store.best_step(),
                     metrics=row or (log.rows[-1] if log.rows else {}), best_accuracy=best,
                     seconds=time.perf_counter() - start,
                     train_images_per_s=train_images / train_seconds if train_seconds else float("nan"),
                     state=state)


def _resume(store: CheckpointStore, state: TrainState, train_iter, say) -> tuple[TrainState, int]:
    """The state and data iterator of the run's latest checkpoint, and the epoch to continue with."""
    step = store.latest_step()
    state = state.replace(**store.restore_variables(state.variables, step))
    state = state.with_train_items(store.restore_train(state.train_items(), step))
    data_state = store.read_json("data", step)
    if data_state is not None:
        train_iter.set_state(data_state["train_iterator"])
    say(f"resumed {store.directory} at step {step} (epoch {int(state.epoch)})")
    return state, int(state.epoch)


def _train_epoch(train_step, state: TrainState, train_iter, mesh, config: TrainConfig, epoch: int,
                 store: CheckpointStore) -> tuple[TrainState, list[float]]:
    """`config.batches_per_epoch` steps; the losses, checked finite (else `NonFiniteLossError`)."""
    losses = []
    bar = _progress(config, epoch) if distributed.is_main() else None
    batch = next(train_iter) if config.batches_per_epoch else None
    for i in range(config.batches_per_epoch):
        state, metrics = train_step(state, put_batch(batch, mesh))
        # The step runs asynchronously: load the next batch meanwhile, but never past the epoch's end, so the
        # iterator state saved with the checkpoint is that of the batches consumed.
        if i + 1 < config.batches_per_epoch:
            batch = next(train_iter)
        loss = float(metrics["loss"])  # syncs; also the non-finite check
        if not math.isfinite(loss):
            raise NonFiniteLossError(
                f"loss is {loss} at step {int(state.step)} (epoch {epoch}); the last good checkpoint "
                f"{store.latest_step()} in {config.ckpt_dir} is kept. Lower --lr or check the data.")
        losses.append(loss)
        if bar is not None:
            bar.set_postfix(loss=f"{loss:.4f}")
            bar.update()
    if bar is not None:
        bar.close()
    return state, losses


def _processes() -> str:
    return f" in {jax.process_count()} processes" if jax.process_count() > 1 else ""


def _silent(*_args, **_kw) -> None:
    pass


def _progress(config: TrainConfig, epoch: int):
    if not config.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=config.batches_per_epoch, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch",
                leave=False)
