"""BatchNorm folded into the convolution before it, for inference.

In eval mode a BatchNorm is a per-channel affine map of its conv's output, so the two are one conv with
kernel ``k * s`` and bias ``(b - mean) * s + beta``, where ``s = gamma / sqrt(var + eps)``. The folded network
skips one pass over every activation. Folding runs in float64 on the host, so the maps match the unfolded
network's to float32 rounding (the test holds them to 1e-4).

    folded_model, folded_variables = fold_batchnorm(model, variables)
    maps = folded_model.apply(folded_variables, x)          # train=False only
"""

from __future__ import annotations

from typing import Any, Mapping

import jax
import numpy as np

from jaxgrasp.models.layers import BN_EPSILON
from jaxgrasp.models.squeezenet import GraspSqueezeNet


def _fold(params: Mapping[str, Any], stats: Mapping[str, Any]) -> dict:
    """Walk the trees: every unit holding ``conv`` and ``bn`` becomes a ``conv`` with a bias; the rest is copied."""
    out = {}
    for name, sub in params.items():
        if not isinstance(sub, Mapping):
            out[name] = np.asarray(sub)
        elif "conv" in sub and "bn" in sub:
            conv, bn, running = sub["conv"], sub["bn"], stats[name]["bn"]
            kernel = np.asarray(conv["kernel"], np.float64)
            bias = np.asarray(conv["bias"], np.float64) if "bias" in conv else np.zeros(kernel.shape[-1])
            scale = np.asarray(bn["scale"], np.float64) / np.sqrt(np.asarray(running["var"], np.float64) + BN_EPSILON)
            shift = np.asarray(bn["bias"], np.float64) - np.asarray(running["mean"], np.float64) * scale
            dtype = np.asarray(conv["kernel"]).dtype
            folded = {"kernel": kernel * scale, "bias": bias * scale + shift}
            out[name] = {"conv": {k: v.astype(dtype) for k, v in folded.items()}}
        else:
            out[name] = _fold(sub, stats.get(name, {}))
    return out


def fold_batchnorm(model: GraspSqueezeNet, variables: Mapping[str, Any]) -> tuple[GraspSqueezeNet, dict]:
    """(the inference-only module without BatchNorms, its ``{'params'}``) for ``model`` and its variables."""
    if model.fold_bn:
        raise ValueError("this network's BatchNorms are already folded")
    host = jax.device_get(variables)
    return model.clone(fold_bn=True, frozen_bn=()), {"params": _fold(host["params"], host.get("batch_stats", {}))}


__all__ = ["fold_batchnorm"]
