"""PyTorch side of jaxgrasp: mirrors of the networks and jax <-> torch conversion (needs the torch extra).

Only this subpackage imports torch; ``import jaxgrasp.models`` never does.

    net = jaxgrasp.torch.build_torch('squeezenet')             # the authors' module names
    net.load_state_dict(torch.load(path, weights_only=True))   # their published weights, strict
    variables = jaxgrasp.torch.torch_to_jax(net.state_dict(), 'squeezenet')
    state_dict = jaxgrasp.torch.jax_to_torch(variables, model)
"""

import importlib.util

if importlib.util.find_spec("torch") is None:  # pragma: no cover - depends on the environment
    raise ImportError("jaxgrasp.torch needs PyTorch, which is not installed: pip install 'jaxgrasp[torch]'")

from jaxgrasp.torch.networks import (
    GraspEnsembleTorch,
    GraspSqueezeNetTorch,
    GraspSqueezeNetTorchClass,
    build_torch,
    from_config,
    mirror,
    mirror_fields,
    run_torch,
)

# The conversion needs JAX; it is imported on first use so that loading an export (``from_config``) does not.
_CONVERT = ("ConversionError", "jax_to_torch", "key_map", "load_state_dict_file", "torch_to_jax")


def __getattr__(name):
    if name in _CONVERT:
        from jaxgrasp.torch import convert

        return getattr(convert, name)
    raise AttributeError(f"module 'jaxgrasp.torch' has no attribute {name!r}")


__all__ = [
    "ConversionError", "GraspEnsembleTorch", "GraspSqueezeNetTorch", "GraspSqueezeNetTorchClass", "build_torch",
    "from_config",
    "jax_to_torch", "key_map", "load_state_dict_file", "mirror", "mirror_fields", "run_torch", "torch_to_jax",
]
