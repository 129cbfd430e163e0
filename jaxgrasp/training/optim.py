"""The optimiser of a run: Adam(W) on a warm-up + cosine (or constant) schedule, masked for transfer learning.

One optimiser serves the whole run, frozen phase and thaw included (`jaxgrasp.transfer.masked_optimizer`), so
the optimiser state has one structure from the first step to the last and a resumed run restores it as is.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import optax

from jaxgrasp import transfer


def schedule(config: Any, total_steps: int) -> float | Callable[[Any], Any]:
    """The learning rate of `config.lr_schedule`: `config.lr` (constant), or a linear warm-up over
    `config.warmup_steps` (at most a quarter of the run) then a cosine decay to 1% of `config.lr`."""
    if config.lr_schedule == "constant":
        return config.lr
    if config.lr_schedule == "cosine":
        warmup = min(config.warmup_steps, max(total_steps // 4, 1))
        return optax.warmup_cosine_decay_schedule(0.0, config.lr, warmup, max(total_steps, warmup + 1),
                                                  end_value=config.lr * 0.01)
    raise ValueError(f"--lr-schedule must be constant or cosine, got {config.lr_schedule!r}")


def learning_rate(config: Any, total_steps: int, step: int) -> float:
    """The schedule's value at `step` (for the logs)."""
    lr = schedule(config, total_steps)
    return float(lr(step) if callable(lr) else lr)


def _adam(config: Any, lr) -> optax.GradientTransformation:
    if config.weight_decay > 0:
        return optax.adamw(lr, weight_decay=config.weight_decay)
    return optax.adam(lr)


def make_optimizer(config: Any, total_steps: int, labels: Mapping[str, Any] | None = None, *,
                   thaw_step: int | None = None) -> optax.GradientTransformation:
    """Adam(W) on the run's schedule (`config`: a TrainConfig). With a label tree
    (`jaxgrasp.transfer.param_labels`) frozen leaves get zero updates, and thawing leaves too until the
    update is called with `thawed=True` (at step `thaw_step`), from which they train with Adam from a fresh
    state on the schedule's values from that step on (not a restart of the schedule)."""
    lr = schedule(config, total_steps)
    tx = _adam(config, lr)
    if labels is None:
        return tx
    thaw_step = int(thaw_step or 0)
    thaw_tx = _adam(config, lr if not callable(lr) else (lambda count: lr(count + thaw_step)))
    return transfer.masked_optimizer(tx, labels, thaw_tx=thaw_tx)
