"""A tiny non-trivial squeezenet shared by the export and detector tests (imported by name: pytest puts
tests/ on sys.path)."""

import functools

import jax
import numpy as np

from jaxgrasp import models

NETWORK = {"name": "squeezenet", "options": {}}


@functools.lru_cache(maxsize=None)
def tiny_variables(seed: int = 5) -> dict:
    """Random non-trivial variables (no init compile) with a stronger quality head and a positive width."""
    variables = jax.device_get(models.random_variables(models.build_network(NETWORK), seed))
    variables["params"]["pos_output"]["kernel"] = variables["params"]["pos_output"]["kernel"] * 10
    variables["params"]["width_output"]["kernel"] = variables["params"]["width_output"]["kernel"] * 0.05
    variables["params"]["width_output"]["bias"] = np.full((1,), 0.2, np.float32)
    return variables
