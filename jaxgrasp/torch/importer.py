"""Import a torch state_dict (e.g. the authors' published SqueezeNet) as a jaxgrasp checkpoint.

Loads the file safely, converts it with ``torch_to_jax``, proves the conversion by running the torch mirror
and the linen module on the same random input (refusing to write when they differ), then writes
``variables`` + ``network`` through ``jaxgrasp.checkpoint.save_variables`` into a temporary sibling directory
that replaces ``out`` with one ``os.replace`` (an existing ``out`` only with ``overwrite``).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.atomic import write_directory_atomically
from jaxgrasp.models.params import count_params
from jaxgrasp.models.registry import build_network, describe
from jaxgrasp.torch.convert import ConversionError, load_state_dict_file, torch_to_jax
from jaxgrasp.torch.networks import mirror, run_torch

PARITY_TOLERANCE = 1e-4


@dataclasses.dataclass(frozen=True)
class ImportReport:
    state_dict: str
    out: str
    network: dict
    tensors: int
    params: int
    max_abs_diff: float
    check_size: int


def check_parity(state_dict: Mapping[str, Any], variables: Mapping[str, Any], network, size: int = 64,
                 seed: int = 0) -> float:
    """Largest |torch - jax| over all output maps on one random (1, size, size, C) input, eval mode."""
    model = build_network(network)
    net = mirror(model)
    net.load_state_dict(state_dict, strict=True)
    x = np.random.default_rng(seed).uniform(-1, 1, (1, size, size, model.in_channels)).astype(np.float32)
    ref = run_torch(net, x)
    got = jax.jit(lambda v, inp: model.apply(v, inp, train=False))(variables, jnp.asarray(x))
    return max(float(np.max(np.abs(ref[k] - np.asarray(got[k])))) for k in ref)


def import_state_dict(state_dict_path: str | os.PathLike, network, out: str | os.PathLike, *,
                      overwrite: bool = False, check_size: int = 64, input_spec: dict | None = None) -> ImportReport:
    """Convert ``state_dict_path`` for ``network`` (module, network description or name) and write a checkpoint
    at ``out``, with ``input_spec`` (`jaxgrasp.frames.InputSpec.to_dict()`: what the weights were trained on)."""
    from jaxgrasp.checkpoint import save_variables  # orbax only when writing

    model = build_network(network)
    network_description = describe(model)
    out = pathlib.Path(out).expanduser().absolute()
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: already exists; pass overwrite=True (--overwrite) to replace it")
    state = load_state_dict_file(state_dict_path)
    try:
        variables = torch_to_jax(state, model)
    except ConversionError as exc:
        raise ConversionError(f"{state_dict_path}: {exc}") from None
    diff = check_parity(state, variables, model, size=check_size)
    if not diff < PARITY_TOLERANCE:
        raise ConversionError(f"{state_dict_path}: torch and jax outputs differ by {diff:.3g} after conversion "
                              f"(tolerance {PARITY_TOLERANCE}); nothing written")
    write_directory_atomically(out, lambda tmp: save_variables(
        tmp, variables, network_description, config={"imported_from": os.fspath(state_dict_path)}, input=input_spec))
    return ImportReport(state_dict=os.fspath(state_dict_path), out=os.fspath(out), network=network_description,
                        tensors=len(state), params=count_params(variables["params"]), max_abs_diff=diff,
                        check_size=check_size)
