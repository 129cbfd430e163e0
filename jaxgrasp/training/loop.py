"""The one training loop: data, model, optimiser, epochs of jit steps, validation, checkpoints, logs.

`fit(config)` is what `train.pretrain` (and later `train.finetune`) call; everything a run produces goes
under `config.ckpt_dir` (checkpoints) and `config.log_dir` (metrics.jsonl, TensorBoard events, curves.png,
split.json).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import pathlib
import time
from dataclasses import dataclass

import jax
import numpy as np
import optax

from jaxgrasp import models
from jaxgrasp.checkpoint import CheckpointStore
from jaxgrasp.data.pipeline import make_loader
from jaxgrasp.training.config import TrainConfig
from jaxgrasp.training.data import dataset_and_split, pipeline_config
from jaxgrasp.training.evaluate import decode_distance, evaluate
from jaxgrasp.training.logs import MetricsLog
from jaxgrasp.training.state import TrainState, create_state, make_mesh
from jaxgrasp.training.step import make_eval_step, make_train_step, put_batch, put_replicated

logger = logging.getLogger(__name__)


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


# ------------------------------------------------------------------------------------------------ model
def make_optimizer(config: TrainConfig, total_steps: int) -> optax.GradientTransformation:
    if config.lr_schedule == "constant":
        lr = config.lr
    elif config.lr_schedule == "cosine":
        warmup = min(config.warmup_steps, max(total_steps // 4, 1))
        lr = optax.warmup_cosine_decay_schedule(0.0, config.lr, warmup, max(total_steps, warmup + 1),
                                                end_value=config.lr * 0.01)
    else:
        raise ValueError(f"--lr-schedule must be constant or cosine, got {config.lr_schedule!r}")
    if config.weight_decay > 0:
        return optax.adamw(lr, weight_decay=config.weight_decay)
    return optax.adam(lr)


# ------------------------------------------------------------------------------------------------- loop
def fit(config: TrainConfig, *, say=print) -> RunResult:
    """Train per `config`; returns where everything went and the final metrics."""
    config.validate()
    start = time.perf_counter()
    reader, split = dataset_and_split(config, say=say)
    train_idx, val_idx = split.indices(reader, "train"), split.indices(reader, "val")
    mesh = make_mesh(config.num_devices)
    n_dev = mesh.devices.size
    if config.batch_size % n_dev:
        raise ValueError(f"--batch-size {config.batch_size} does not split over {n_dev} devices")

    model = models.build(config.network, in_channels=config.in_channels, head=config.head)
    spec = models.describe(model)
    variables = models.init_variables(model, jax.random.key(config.seed), (config.input_size, config.input_size))
    total_steps = config.epochs * config.batches_per_epoch
    tx = make_optimizer(config, total_steps)
    state = create_state(variables, tx, config.seed)

    store = CheckpointStore(config.ckpt_dir, keep_best=config.keep_best)
    log_dir = config.log_dir
    log = MetricsLog(log_dir, resume=config.resume)
    split.save(log_dir / "split.json")
    pcfg = pipeline_config(config)
    train_iter = iter(make_loader(reader, train_idx, pcfg, train=True))
    val_loader = make_loader(reader, val_idx, pcfg, train=False)

    first_epoch = 0
    if config.resume and store.latest_step() is not None:
        step = store.latest_step()
        state = state.replace(**store.restore_variables(state.variables, step))
        state = state.with_train_items(store.restore_train(state.train_items(), step))
        data_state = store.read_json("data", step)
        if data_state is not None:
            train_iter.set_state(data_state["train_iterator"])
        first_epoch = int(state.epoch)
        say(f"resumed {config.ckpt_dir} at step {step} (epoch {first_epoch})")

    state = put_replicated(state, mesh)
    train_step = make_train_step(model, tx, mesh, loss_kind=config.loss)
    eval_step = make_eval_step(model, mesh, loss_kind=config.loss)
    say(f"training {config.network} on {len(train_idx)} samples, validating on {len(val_idx)} "
        f"({config.dataset}, {config.input_size}px, {n_dev} device(s)); checkpoints -> {config.ckpt_dir}")

    row: dict = {}
    train_seconds, train_images = 0.0, 0
    try:
        for epoch in range(first_epoch, config.epochs):
            losses = []
            bar = _progress(config, epoch)
            epoch_start = time.perf_counter()
            for _ in range(config.batches_per_epoch):
                batch = next(train_iter)
                state, metrics = train_step(state, put_batch(batch, mesh))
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
            epoch_seconds = time.perf_counter() - epoch_start
            if epoch > first_epoch or first_epoch == config.epochs - 1:  # the first epoch includes compilation
                train_seconds += epoch_seconds
                train_images += config.batches_per_epoch * config.batch_size
            val_metrics, _ = evaluate(eval_step, state.variables, val_loader, lambda b: put_batch(b, mesh),
                                      top_k=config.top_k, max_batches=config.val_batches,
                                      min_distance=decode_distance(config.input_size, config.crop_size))
            state = state.replace(epoch=state.epoch + 1)
            row = {"epoch": epoch + 1, "step": int(state.step), "train_loss": float(np.mean(losses)),
                   **val_metrics, "epoch_seconds": epoch_seconds,
                   "lr": float(_lr_at(config, total_steps, int(state.step)))}
            log.write(row)
            store.save(int(state.step), variables=jax.device_get(state.variables), network=spec,
                       train=jax.device_get(state.train_items()), config=dataclasses.asdict(config),
                       data={"train_iterator": train_iter.get_state()},
                       metrics={"val_accuracy": val_metrics["val_accuracy"]})
            say(f"epoch {epoch + 1}/{config.epochs}: train loss {row['train_loss']:.4f}, "
                f"val loss {row['val_loss']:.4f}, val accuracy {row['val_accuracy']:.3f} "
                f"(top-{config.top_k} {row[f'val_top{config.top_k}_accuracy']:.3f})")
    finally:
        store.close()
        log.close()
        _close(train_iter)
    curves = log.plot(title=f"{config.network} on {config.dataset}")
    rows = log.rows
    best = max((r["val_accuracy"] for r in rows), default=float("nan"))
    return RunResult(ckpt_dir=config.ckpt_dir, log_dir=log_dir, curves=curves, best_step=store.best_step(),
                     metrics=row or (rows[-1] if rows else {}), best_accuracy=best,
                     seconds=time.perf_counter() - start,
                     train_images_per_s=train_images / train_seconds if train_seconds else float("nan"),
                     state=state)


def _lr_at(config: TrainConfig, total_steps: int, step: int) -> float:
    if config.lr_schedule == "constant":
        return config.lr
    warmup = min(config.warmup_steps, max(total_steps // 4, 1))
    return optax.warmup_cosine_decay_schedule(0.0, config.lr, warmup, max(total_steps, warmup + 1),
                                              end_value=config.lr * 0.01)(step)


def _progress(config: TrainConfig, epoch: int):
    if not config.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=config.batches_per_epoch, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch",
                leave=False)


def _close(iterator) -> None:
    close = getattr(iterator, "close", None)
    if close is not None:
        close()
