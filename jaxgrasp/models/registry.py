"""Network registry: names -> configured ``GraspSqueezeNet``, the network description that rebuilds one, and its
init.

A network description is ``{'name': ..., 'options': {...}}`` (what checkpoints store as ``network``); options
are JSON-able (lists for tuples) and hold every resolved setting, so a description rebuilds the same net even
if defaults change. (An "input spec" is something else: what the network was trained on,
``jaxgrasp.frames.InputSpec``.)
"""

from __future__ import annotations

import functools
from typing import Any, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.models.ensemble import GraspEnsemble, members_of
from jaxgrasp.models.squeezenet import ASPP_PLACEMENTS, HEADS, GraspSqueezeNet, default_aspp_channels

# name -> (fixed fields, options the name accepts besides in_channels)
NETWORKS: dict[str, tuple[dict[str, Any], tuple[str, ...]]] = {
    "squeezenet": ({"cbam": False, "aspp": False}, ("head", "head_features")),
    "cbam-squeezenet": ({"cbam": True, "aspp": False}, ("head", "head_features", "cbam_reduction")),
    "cbam-aspp-squeezenet": ({"cbam": True, "aspp": True},
                             ("head", "head_features", "cbam_reduction", "aspp_rates", "aspp_placement",
                              "aspp_channels")),
}


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"option {name} must be a positive integer, got {value!r}")
    return value


def _checked(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """Validate and normalise options for network ``name`` (tuples for lists, resolved defaults)."""
    allowed = (*NETWORKS[name][1], "members")
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"network {name!r} takes no option(s) {unknown}; it accepts in_channels and {list(allowed)}")
    out = dict(options)
    if "members" in out:
        _positive_int("members", out["members"])
    if "head" in out and out["head"] not in HEADS:
        raise ValueError(f"option head must be one of {HEADS}, got {out['head']!r}")
    if "cbam_reduction" in out:
        _positive_int("cbam_reduction", out["cbam_reduction"])
    if "head_features" in out:
        _positive_int("head_features", out["head_features"])
    if "aspp_rates" in out:
        rates = tuple(out["aspp_rates"])
        for r in rates:
            _positive_int("aspp_rates", r)
        if not rates:
            raise ValueError("option aspp_rates must hold at least one rate")
        out["aspp_rates"] = rates
    if "aspp_placement" in out and out["aspp_placement"] not in ASPP_PLACEMENTS:
        raise ValueError(f"option aspp_placement must be one of {ASPP_PLACEMENTS}, got {out['aspp_placement']!r}")
    if out.get("aspp_channels") is not None:
        _positive_int("aspp_channels", out["aspp_channels"])
    return out


def build(name: str, in_channels: int = 1, **options: Any) -> GraspSqueezeNet:
    """The linen module for network ``name`` ('squeezenet', 'cbam-squeezenet', 'cbam-aspp-squeezenet').

    ``in_channels``: 1 depth, 3 RGB, 4 RGB-D. Options: ``head`` ('regression' | 'classification'),
    ``head_features`` (conv10's width, the authors' 4 by default),
    ``cbam_reduction`` (CBAM nets), ``aspp_rates``, ``aspp_placement`` ('conv10' | 'fire9'), ``aspp_channels``
    (ASPP net), ``members`` (any net; above 1 an ensemble of that many, `jaxgrasp.models.ensemble`).
    ``build(**describe(model))`` also works: an ``options`` mapping is merged in.
    """
    if name not in NETWORKS:
        raise ValueError(f"unknown network {name!r}; known: {sorted(NETWORKS)}")
    nested = options.pop("options", None) or {}
    options = {**nested, **options}
    in_channels = options.pop("in_channels", in_channels)
    _positive_int("in_channels", in_channels)
    options = _checked(name, options)
    members = options.pop("members", 1)
    if members > 1:
        return GraspEnsemble(in_channels=in_channels, members=members, **NETWORKS[name][0], **options)
    return GraspSqueezeNet(in_channels=in_channels, **NETWORKS[name][0], **options)


def describe(model: GraspSqueezeNet) -> dict[str, Any]:
    """The network description ``{'name', 'options'}`` that rebuilds ``model``: ``build(**describe(model))``."""
    if not isinstance(model, GraspSqueezeNet):
        raise TypeError(f"describe expects a GraspSqueezeNet from jaxgrasp.models.build, got {type(model).__name__}")
    found = [(name, allowed) for name, (fixed, allowed) in NETWORKS.items()
             if all(getattr(model, k) == v for k, v in fixed.items())]
    if not found:
        raise ValueError(f"no registered network has cbam={model.cbam}, aspp={model.aspp}")
    name, allowed = found[0]
    options: dict[str, Any] = {"in_channels": model.in_channels}
    for key in allowed:
        value = getattr(model, key)
        if key == "aspp_rates":
            value = [int(r) for r in value]
        elif key == "aspp_channels" and value is None:
            value = default_aspp_channels(model.aspp_placement, model.head_features)
        options[key] = value
    if members_of(model) > 1:  # absent for a single network, so its description is what it always was
        options["members"] = members_of(model)
    return {"name": name, "options": options}


def build_network(network: Mapping[str, Any] | GraspSqueezeNet | str) -> GraspSqueezeNet:
    """A module from a network description (``describe``'s dict), a module (returned as is) or a bare name."""
    if isinstance(network, GraspSqueezeNet):
        return network
    if isinstance(network, str):
        return build(network)
    if not isinstance(network, Mapping) or "name" not in network:
        raise ValueError(f"a network description is a dict with 'name' and 'options', got {network!r}")
    return build(network["name"], **dict(network.get("options", {})))


# The size every init is traced at: parameters depend on the input's channels, never on its size, so one
# size lets the jit cache (and the persistent XLA cache) serve every init of a network, whatever the run's size.
INIT_SIZE = 32


@functools.partial(jax.jit, static_argnums=0)
def _init(model: nn.Module, rng: jax.Array) -> dict:
    variables = model.init(rng, jnp.zeros((1, INIT_SIZE, INIT_SIZE, model.in_channels), jnp.float32), train=False)
    return {"params": variables["params"], "batch_stats": variables["batch_stats"]}


def init_variables(model: nn.Module, rng: jax.Array) -> dict:
    """Fresh ``{'params', 'batch_stats'}`` for ``model``, the same for any input size. Compiled once per network
    configuration (modules compare by their fields): an init compiles for 10-20 s on a CPU."""
    return _init(model, rng)


def abstract_variables(model: nn.Module) -> dict:
    """``{'params', 'batch_stats'}`` as ``jax.ShapeDtypeStruct`` leaves, traced without compiling anything:
    the restore target for checkpoints and the reference structure for conversions (init compiles for seconds)."""
    x = jax.ShapeDtypeStruct((1, INIT_SIZE, INIT_SIZE, model.in_channels), jnp.float32)
    shapes = jax.eval_shape(lambda k, inp: model.init(k, inp, train=False), jax.random.key(0), x)
    return {c: shapes[c] for c in ("params", "batch_stats")}


def random_variables(model: nn.Module, seed: int = 0) -> dict:
    """Random ``{'params', 'batch_stats'}`` with non-trivial BatchNorm (scale, bias, running mean and var all
    random), without compiling an init: for parity and round-trip tests, where zero means and unit variances
    would hide a swapped statistic."""
    rng = np.random.default_rng(seed)

    def draw(path, leaf):
        name = path[-1].key
        shape = leaf.shape
        if name == "kernel":
            value = rng.normal(0.0, 1.0 / np.sqrt(np.prod(shape[:-1])), shape)
        elif name in ("scale", "var"):
            value = rng.uniform(0.5, 1.5, shape)
        else:  # bias, mean
            value = rng.normal(0.0, 0.1, shape)
        return jnp.asarray(value, jnp.float32)

    return jax.tree_util.tree_map_with_path(draw, abstract_variables(model))
