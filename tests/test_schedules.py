"""The learning-rate schedules users run with: the cosine warm-up, and the shifted schedule of a thawed group
(every fast `fit` test trains at a constant rate)."""

import math
from types import SimpleNamespace

import jax.numpy as jnp
import optax
import pytest

from jaxgrasp import transfer
from jaxgrasp.training.optim import learning_rate, make_optimizer

COSINE = SimpleNamespace(lr=1e-2, lr_schedule="cosine", warmup_steps=10, weight_decay=0.0)


def test_cosine_warms_up_linearly_then_decays_to_one_percent():
    lr = [learning_rate(COSINE, 100, step) for step in range(101)]
    assert lr[0] == 0.0 and lr[5] == pytest.approx(5e-3) and lr[10] == pytest.approx(1e-2)
    assert all(a < b for a, b in zip(lr[:10], lr[1:11])) and all(a >= b for a, b in zip(lr[10:], lr[11:]))
    assert lr[55] == pytest.approx(1e-4 + (1e-2 - 1e-4) * 0.5 * (1 + math.cos(math.pi * 45 / 90)))
    assert lr[100] == pytest.approx(1e-4)
    # the warm-up is at most a quarter of a short run
    assert learning_rate(COSINE, 20, 5) == pytest.approx(1e-2)


def test_a_thawed_group_trains_on_the_schedule_from_the_thaw_step_on():
    params = {"frozen": jnp.ones(3), "head": jnp.ones(3)}
    labels = {"frozen": transfer.THAWING, "head": transfer.TRAINABLE}
    tx = optax.with_extra_args_support(make_optimizer(COSINE, 100, labels, thaw_step=40))
    state = tx.init(params)
    grads = {"frozen": jnp.full(3, 0.5), "head": jnp.full(3, 0.5)}
    held, _ = tx.update(grads, state, params, thawed=False)
    assert float(jnp.abs(held["frozen"]).max()) == 0.0
    assert float(held["head"][0]) == pytest.approx(-learning_rate(COSINE, 100, 0), abs=1e-9)  # step 0: lr 0
    thawed, _ = tx.update(grads, state, params, thawed=True)
    # Adam's first step is lr * sign(g): the thawed group's first step uses the schedule at step 40, not at 0
    assert float(thawed["frozen"][0]) == pytest.approx(-learning_rate(COSINE, 100, 40), rel=1e-4)
    assert learning_rate(COSINE, 100, 40) > 5e-3
