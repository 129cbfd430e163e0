"""Conversion between jaxgrasp variables ``{'params', 'batch_stats'}`` and torch state_dicts of the mirrors.

The map is one torch key to one flax leaf, derived from the mirror's modules:

    =============================================  ===============================================
    torch (state_dict key)                         flax (variables path)
    =============================================  ===============================================
    ``<m>.weight`` of a Conv2d (O, I, kh, kw)      ``params/<m>/kernel`` (kh, kw, I, O)
    ``<m>.bias`` of a Conv2d                       ``params/<m>/bias``
    ``<m>.weight`` / ``.bias`` of a BatchNorm2d    ``params/<m>/scale`` / ``params/<m>/bias``
    ``<m>.running_mean`` / ``.running_var``        ``batch_stats/<m>/mean`` / ``batch_stats/<m>/var``
    ``<m>.num_batches_tracked``                    (none: flax keeps no counter)
    =============================================  ===============================================

where ``<m>`` is the module path with each Sequential index 0 read as ``conv`` and 1 as ``bn``
(``fire2.squeeze.0`` <-> ``fire2/squeeze/conv``) and a ModuleList index joined to the list's name the way
linen names list members (``aspp.atrous.1.0`` <-> ``aspp/atrous_1/conv``). Values are copied (a transpose for
kernels), so a round trip is bit-exact on every weight and statistic. ``num_batches_tracked`` is dropped on
import and written as ``num_batches_tracked`` (default 0) on export; it only matters to torch's BN with
``momentum=None``, which these nets do not use. Any missing, unexpected or mis-shaped entry is refused with an
error naming it.
"""

from __future__ import annotations

import collections
import os
from typing import Any, Mapping

import jax.numpy as jnp
import numpy as np
import torch
from torch import nn

from jaxgrasp.models.registry import abstract_variables, build_network, describe
from jaxgrasp.paths import COLLECTIONS, flatten, unflatten
from jaxgrasp.torch.networks import mirror

_CONV = {"weight": ("params", "kernel"), "bias": ("params", "bias")}
_BN = {"weight": ("params", "scale"), "bias": ("params", "bias"), "running_mean": ("batch_stats", "mean"),
       "running_var": ("batch_stats", "var"), "num_batches_tracked": None}


class ConversionError(ValueError):
    """A state_dict or variables tree that does not fit the network it is converted for."""


def _flax_module_path(net: nn.Module, torch_name: str) -> tuple[str, ...]:
    """Flax module path of torch module ``torch_name``: a Sequential's index 0 is ``conv`` and 1 ``bn``; a
    ModuleList's index i joins its name as linen names list members (``atrous.2`` -> ``atrous_2``)."""
    out: list[str] = []
    module = net
    for part in torch_name.split("."):
        if isinstance(module, nn.Sequential):
            if part not in ("0", "1"):
                raise ConversionError(f"torch module {torch_name!r}: only Sequential indices 0 (conv) and 1 (bn) "
                                      f"hold parameters in the mirrors")
            out.append("conv" if part == "0" else "bn")
        elif isinstance(module, nn.ModuleList):
            out[-1] = f"{out[-1]}_{part}"
        else:
            out.append(part)
        module = getattr(module, part) if not part.isdigit() else module[int(part)]
    return tuple(out)


def key_map(net: nn.Module) -> dict[str, tuple[str, ...] | None]:
    """torch state_dict key -> flax path (collection first), or None for keys flax has no leaf for."""
    mapping: dict[str, tuple[str, ...] | None] = {}
    for name, module in net.named_modules():
        table = _CONV if isinstance(module, nn.Conv2d) else _BN if isinstance(module, nn.BatchNorm2d) else None
        if table is None:
            continue
        path = _flax_module_path(net, name)
        own = module.state_dict(keep_vars=True)  # a bias-free conv has no 'bias' entry
        for attr, target in table.items():
            if attr in own:
                mapping[f"{name}.{attr}"] = None if target is None else (target[0], *path, target[1])
    expected = set(net.state_dict())
    if set(mapping) != expected:  # a mirror with a layer type this map does not know
        raise ConversionError(f"no flax path for torch keys {sorted(expected - set(mapping))}")
    return mapping


def _expected_flax(model) -> dict[str, tuple[int, ...]]:
    return {p: tuple(v.shape) for p, v in flatten(abstract_variables(model)).items()}


def _torch_to_flax_value(key: str, value: np.ndarray) -> np.ndarray:
    return value.transpose(2, 3, 1, 0) if key.endswith(".weight") and value.ndim == 4 else value


def _flax_to_torch_value(path: str, value: np.ndarray) -> np.ndarray:
    return value.transpose(3, 2, 0, 1) if path.endswith("/kernel") else value


def torch_to_jax(state_dict: Mapping[str, torch.Tensor], network) -> dict:
    """jaxgrasp variables from a torch state_dict of ``network`` (a linen module, spec dict or name)."""
    model = build_network(network)
    net = mirror(model)
    name = describe(model)["name"]
    expected = net.state_dict()
    for key in state_dict:
        if key not in expected:
            raise ConversionError(f"state_dict key {key!r} is unexpected: the {name!r} mirror has no such entry")
    for key, ref in expected.items():
        if key not in state_dict:
            raise ConversionError(f"state_dict lacks key {key!r} that the {name!r} mirror expects "
                                  f"(shape {tuple(ref.shape)})")
        if tuple(state_dict[key].shape) != tuple(ref.shape):
            raise ConversionError(f"state_dict key {key!r} has shape {tuple(state_dict[key].shape)}, the {name!r} "
                                  f"mirror expects {tuple(ref.shape)}")
    flat = {}
    for key, path in key_map(net).items():
        if path is None:
            continue
        value = state_dict[key].detach().cpu()
        value = value.numpy() if value.dtype == torch.float32 else value.to(torch.float32).numpy()
        flat["/".join(path)] = jnp.asarray(_torch_to_flax_value(key, value))
    want = _expected_flax(model)
    got = {p: tuple(v.shape) for p, v in flat.items()}
    if got != want:  # the key map and the linen module disagree: a bug here, not in the input
        raise ConversionError(f"converted tree differs from {name!r}'s variables at {sorted(set(got) ^ set(want))}")
    return unflatten(flat)


def jax_to_torch(variables: Mapping[str, Any], network, *, num_batches_tracked: int = 0
                 ) -> collections.OrderedDict[str, torch.Tensor]:
    """A state_dict for ``network``'s torch mirror from jaxgrasp variables (``load_state_dict(strict=True)``)."""
    model = build_network(network)
    net = mirror(model)
    name = describe(model)["name"]
    for collection in COLLECTIONS:
        if collection not in variables:
            raise ConversionError(f"variables lack the {collection!r} collection; they hold {sorted(variables)}")
    flat = flatten({c: variables[c] for c in COLLECTIONS})
    want = _expected_flax(model)
    for path in flat:
        if path not in want:
            raise ConversionError(f"variables entry {path!r} is unexpected: {name!r} has no such leaf")
    for path, shape in want.items():
        if path not in flat:
            raise ConversionError(f"variables lack {path!r} that {name!r} expects (shape {shape})")
        if tuple(np.shape(flat[path])) != shape:
            raise ConversionError(f"variables entry {path!r} has shape {tuple(np.shape(flat[path]))}, "
                                  f"{name!r} expects {shape}")
    out: collections.OrderedDict[str, torch.Tensor] = collections.OrderedDict()
    for key, path in key_map(net).items():
        if path is None:
            out[key] = torch.tensor(int(num_batches_tracked), dtype=torch.int64)
            continue
        leaf = "/".join(path)
        value = np.array(flat[leaf], dtype=np.float32)  # a writable copy, detached from the jax buffer
        out[key] = torch.from_numpy(np.ascontiguousarray(_flax_to_torch_value(leaf, value)))
    return collections.OrderedDict((k, out[k]) for k in net.state_dict())


def load_state_dict_file(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """A state_dict saved with ``torch.save``, read safely (``weights_only=True``) onto the CPU."""
    try:
        state = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such state_dict file") from None
    except Exception as exc:  # torch raises several types for non-checkpoint or pickled-module files
        raise ConversionError(f"{path}: not a torch state_dict readable with weights_only=True ({exc})") from exc
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise ConversionError(f"{path}: expected a state_dict (a mapping of names to tensors), got "
                              f"{type(state).__name__}")
    return dict(state)
