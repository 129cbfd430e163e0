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
from jaxgrasp.errors import UserError
from jaxgrasp.frames import input_spec_from_config
from jaxgrasp.training import distributed, preemption
from jaxgrasp.training.config import TrainConfig
from jaxgrasp.training.data import dataset_and_split
from jaxgrasp.training.evaluate import evaluate
from jaxgrasp.training.logs import MetricsLog
from jaxgrasp.training.optim import learning_rate, make_optimizer
from jaxgrasp.training.preemption import PreemptionGuard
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
    its defaults), so that a run opens it once. Everything that can refuse the run (flags, data set, --init,
    transfer patterns, the first frame) is checked before an earlier run in the output folders is set aside.
    SIGTERM/SIGINT stop it at the next step boundary with a checkpoint (`jaxgrasp.training.preemption`).

    In a run of several processes (`jaxgrasp.training.distributed`) every process calls `fit` with the same
    config; only process 0 prints (`say`), writes logs and figures; all take part in the checkpoint saves."""
    config.validate()
    start = time.perf_counter()
    main = distributed.is_main()
    say = say if main else _silent

    # -- setup: data, devices, network, transfer, optimiser, checkpoints, logs
    reader, split = dataset_and_split(config, say=say)
    train_idx, val_idx = split.indices(reader, "train"), split.indices(reader, "val")
    mesh = make_mesh(config.num_devices, batch_size=config.batch_size)
    if config.batch_size % mesh.devices.size:
        raise ValueError(f"--batch-size {config.batch_size} does not split over {mesh.devices.size} devices")
    resuming = _resuming(config)
    distributed.barrier("fit: checkpoints looked up")
    if config.init and init is None:
        init = read_checkpoint(config.init, variables=not resuming)  # a resumed run restores its own
    check_first_frame(config, reader, train_idx)
    model = build_model(config, init.network if init else None)
    fresh = models.init_variables(model, jax.random.key(config.seed))
    plan = transfer.plan(config, fresh, init.variables if init and not resuming else None, source=str(config.init))
    total_steps = config.epochs * config.batches_per_epoch
    tx = make_optimizer(config, total_steps, plan.labels, thaw_step=plan.thaw_step)
    state = create_state(plan.variables, tx, config.seed)
    shard_index, shard_count = distributed.process_shard(batch_sharded(mesh), config.batch_size)
    data = PipelineConfig.from_train(config, shard_index=shard_index, shard_count=shard_count)
    train_loader = make_loader(reader, train_idx, data, train=True)
    val_loader = make_loader(reader, val_idx, data, train=False)
    if not resuming and main:  # nothing above refused the run: only now make room for it
        for old, new in set_aside(config.ckpt_dir, config.log_dir):
            say(f"{old} held an earlier run: moved it to {new} (--resume continues a run instead)")
    distributed.barrier("fit: earlier run set aside")
    for line in plan.summary():
        say(line)

    store = CheckpointStore(config.ckpt_dir, keep_best=config.keep_best)
    log = MetricsLog(config.log_dir, resume=resuming, writes=main)
    if main:
        split.save(config.log_dir / "split.json")
    train_iter = iter(train_loader)
    first_epoch, partial = 0, Partial()
    if resuming:
        state, partial = _resume(store, state, train_iter, say)
        first_epoch = int(state.epoch)
        log.keep_epochs(first_epoch)  # rows of epochs whose checkpoint a kill -9 lost are written again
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

    def save(state: TrainState, metrics: dict | None = None, partial: Partial | None = None) -> None:
        """One checkpoint; `partial`: the batches and losses of the unfinished epoch (a mid-epoch save)."""
        extra = {} if partial is None else {"epoch_batches": partial.batches, "epoch_losses": partial.losses}
        if int(state.step) in store.steps():  # the unvalidated checkpoint this run resumed from, superseded
            store.delete(int(state.step))
        store.save(int(state.step), variables=distributed.to_host(state.variables), network=network,
                   train=distributed.to_host(state.train_items()), config=dataclasses.asdict(config),
                   data={"train_iterator": train_iter.get_state(), **extra}, input=input_spec.to_dict(),
                   metrics=metrics)

    # -- epochs: train steps, evaluation, save
    row: dict = {}
    train_seconds, train_images = 0.0, 0
    try:
        with PreemptionGuard() as guard:
            for epoch in range(first_epoch, config.epochs):
                preemption.fault_point("epoch")
                if guard.requested and epoch > first_epoch:  # signalled during the last save or validation
                    store.wait()
                    raise guard.stop(f"checkpoint {int(state.step)} (end of epoch {epoch}) written to "
                                     f"{config.ckpt_dir}")
                epoch_start = time.perf_counter()
                state, partial = _train_epoch(train_step_for(epoch), state, train_iter, mesh, config, epoch, store,
                                              guard, partial)
                if partial.batches < config.batches_per_epoch:  # stopped by a signal
                    save(state, partial=partial)
                    store.wait()
                    raise guard.stop(f"checkpoint {int(state.step)} (epoch {epoch + 1}, batch {partial.batches} of "
                                     f"{config.batches_per_epoch}) written to {config.ckpt_dir}")
                epoch_seconds = time.perf_counter() - epoch_start
                if epoch > first_epoch or first_epoch == config.epochs - 1:  # the first epoch includes compilation
                    train_seconds += epoch_seconds
                    train_images += config.batches_per_epoch * config.batch_size
                try:
                    val_metrics, _ = evaluate(eval_step, state.variables, val_loader, lambda b: put_batch(b, mesh),
                                              top_k=config.top_k, max_batches=config.val_batches,
                                              min_distance=min_distance, iou_threshold=config.iou_threshold)
                except Exception:
                    save(state, partial=partial)  # the epoch's training is kept; --resume validates it again
                    store.wait()
                    raise
                state = state.replace(epoch=state.epoch + 1)
                row = {"epoch": epoch + 1, "step": int(state.step), "train_loss": float(np.mean(partial.losses)),
                       **val_metrics, "epoch_seconds": epoch_seconds,
                       "lr": learning_rate(config, total_steps, int(state.step))}
                log.write(row)
                save(state, metrics={"val_accuracy": val_metrics["val_accuracy"]})
                partial = Partial()
                preemption.fault_point("save")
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


class NothingToResumeError(UserError):
    """--resume found no checkpoint in the run's folder."""


def _resuming(config: TrainConfig) -> bool:
    """Whether this run continues one: --resume (an error when there is nothing to continue) or
    --resume-or-start (continue when there is a run, else start one)."""
    if not (config.resume or config.resume_or_start):
        return False
    if latest_step(config.ckpt_dir) is not None:
        return True
    if config.resume_or_start:
        return False
    raise NothingToResumeError(
        f"--resume: {config.ckpt_dir} holds no checkpoint to continue from; run without --resume to start a "
        "fresh run, or with --resume-or-start to continue a run when there is one and start one otherwise")


def check_first_frame(config: TrainConfig, reader, indices) -> None:
    """Refuse a --crop-size larger than the frames, read from the split's first sample."""
    if not len(indices):
        return
    try:
        sample = reader[int(indices[0])]
    except Exception:  # a bad first sample is the pipeline's to report and count
        return
    shape = sample.shape
    if shape is not None and config.crop_size > min(shape):
        where = next(iter(sample.paths.values()), sample.name) if sample.paths else sample.name
        hint = " (or use --recipe cornell-crops, the crop set's recipe)" if config.dataset == "cornell-crops" else ""
        raise ValueError(f"--crop-size {config.crop_size} is larger than the frames of --dataset {config.dataset} "
                         f"({shape[1]}x{shape[0]}, {where}): give --crop-size {min(shape)} or less{hint}")


@dataclass
class Partial:
    """The part of an epoch trained so far: batches and their losses (all of them at the epoch's end)."""

    batches: int = 0
    losses: list = dataclasses.field(default_factory=list)


def _resume(store: CheckpointStore, state: TrainState, train_iter, say) -> tuple[TrainState, Partial]:
    """The state and data iterator of the run's newest readable checkpoint, and the part of its epoch
    already trained (a checkpoint written on a signal or before a failed validation)."""
    step = store.newest_readable_step(say=say)
    state = state.replace(**store.restore_variables(state.variables, step))
    state = state.with_train_items(store.restore_train(state.train_items(), step))
    data_state = store.read_json("data", step) or {}
    if "train_iterator" in data_state:
        train_iter.set_state(data_state["train_iterator"])
    partial = Partial(int(data_state.get("epoch_batches", 0)), list(data_state.get("epoch_losses", [])))
    within = f", batch {partial.batches}" if partial.batches else ""
    say(f"resumed {store.directory} at step {step} (epoch {int(state.epoch)}{within})")
    return state, partial


def _train_epoch(train_step, state: TrainState, train_iter, mesh, config: TrainConfig, epoch: int,
                 store: CheckpointStore, guard, partial: Partial) -> tuple[TrainState, Partial]:
    """The epoch's remaining steps after `partial`; the losses checked finite (else `NonFiniteLossError`).
    Stops early at the step boundary after a signal (`guard.requested`): the returned Partial then holds
    fewer than `config.batches_per_epoch` batches."""
    losses, done = list(partial.losses), partial.batches
    bar = _progress(config, epoch, done) if distributed.is_main() else None
    batch = next(train_iter) if done < config.batches_per_epoch else None
    for i in range(done, config.batches_per_epoch):
        state, metrics = train_step(state, put_batch(batch, mesh))
        if i == done:  # while the first step runs: the last checkpoint's save is finished, and on disk
            store.wait()
        preemption.fault_point("step")
        # The step runs asynchronously: load the next batch meanwhile, but never past the epoch's end or a
        # signal, so the iterator state saved with the checkpoint is that of the batches consumed.
        stop = guard.requested
        if i + 1 < config.batches_per_epoch and not stop:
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
        if stop:
            done = i + 1
            break
    else:
        done = config.batches_per_epoch
    if bar is not None:
        bar.close()
    return state, Partial(done, losses)


def _processes() -> str:
    return f" in {jax.process_count()} processes" if jax.process_count() > 1 else ""


def _silent(*_args, **_kw) -> None:
    pass


def _progress(config: TrainConfig, epoch: int, done: int = 0):
    if not config.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=config.batches_per_epoch, initial=done, desc=f"epoch {epoch + 1}/{config.epochs}",
                unit="batch", leave=False)
