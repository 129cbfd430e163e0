"""Exports of a checkpoint for a robot without JAX (the JAX side): torch state_dict, TorchScript or ONNX, each
written only after it reproduces the JAX model.

Every export is one model file plus its JSON sidecar (`jaxgrasp.export_runtime`, the side that loads and runs
exports without JAX, describes both). The parity check runs the *written* file (read back from a temporary
path through `export_runtime.predictor`: the safetensors/pt weights into a fresh mirror, the TorchScript file
with ``torch.jit.load``, the ONNX file with onnxruntime when installed) on a sample input (a synthetic scene
prepared like a camera frame) and compares every output map with the JAX model. Over the tolerance (1e-4)
nothing is written: the temporary files are removed and `ParityError` says by how much and on which map.
Otherwise the files are moved into place with ``os.replace`` (atomic on one file system).

torch, safetensors, onnx and onnxruntime are optional here (imported by the writers that need them), so
`GraspDetector.from_checkpoint` can use `read_for_inference` and `jax_forward` where only JAX is installed.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib
import uuid
import warnings
from typing import Any, Mapping

import jax
import numpy as np

from jaxgrasp import models
from jaxgrasp.checkpoint import read_checkpoint
from jaxgrasp.data.depth import inpaint_depth
from jaxgrasp.data.synthetic import generate_sample
from jaxgrasp.data.transforms import crop_centre, input_image, sample_matrix, warp_image
from jaxgrasp.decode import decode_distance
from jaxgrasp.export_runtime import (
    FORMATS,
    ONNX_INPUT,
    SIDECAR_VERSION,
    SUFFIXES,
    TORCHSCRIPT_EXTRA,
    ExportError,
    predictor,
    sidecar_path,
    torch_predict,
)
from jaxgrasp.frames import InputSpec, checkpoint_input_spec
from jaxgrasp.grasp import WIDTH_SCALE

WEIGHT_SUFFIXES = {".safetensors": "safetensors", ".pt": "pt", ".pth": "pt"}
TOLERANCE = 1e-4

# The three lines that load a 'torch' export without JAX (docs/robot.md); {sidecar}/{weights} are paths.
TORCH_SNIPPET = """\
import json; from safetensors.torch import load_file; from jaxgrasp.torch.networks import from_config
net = from_config(json.load(open("{sidecar}"))).eval()
net.load_state_dict(load_file("{weights}"))  # net(x): x (B, C, S, S) float32 -> ({outputs})"""
TORCH_PT_SNIPPET = """\
import json, torch; from jaxgrasp.torch.networks import from_config
net = from_config(json.load(open("{sidecar}"))).eval()
net.load_state_dict(torch.load("{weights}", weights_only=True))"""
TORCHSCRIPT_SNIPPET = 'import torch; net = torch.jit.load("{weights}").eval()'
ONNX_SNIPPET = ('import onnxruntime; session = onnxruntime.InferenceSession("{weights}")  '
                '# session.run(None, {{"image": x}})')



class ParityError(ExportError):
    """An exported model whose outputs differ from the JAX model's by more than the tolerance."""


@dataclasses.dataclass(frozen=True)
class ExportResult:
    path: pathlib.Path
    sidecar: pathlib.Path
    format: str
    max_abs_diff: float
    tolerance: float
    checked: str  # what ran in the parity check
    input_spec: InputSpec
    input_source: str
    step: int
    network: dict
    snippet: str


def read_for_inference(directory: str | os.PathLike, step: int | str | None = None):
    """The checkpoint (`jaxgrasp.checkpoint.read_checkpoint`: best step, else latest) with its input spec and
    where that came from, checked against the network's input channels: (checkpoint, spec, spec source)."""
    checkpoint = read_checkpoint(directory, step)
    spec, source = checkpoint_input_spec(checkpoint.input, checkpoint.config)
    model = models.build_network(checkpoint.network)
    if model.in_channels != spec.in_channels:
        raise ExportError(f"{directory}: the network takes {model.in_channels} input channel(s), but the input "
                          f"spec of its checkpoint ({source}) is {'+'.join(spec.channels)} ({spec.in_channels})")
    return checkpoint, spec, source


@functools.lru_cache(maxsize=8)
def _jax_forward(network_json: str, folded: bool):
    model = models.build_network(json.loads(network_json)).clone(fold_bn=folded)
    return jax.jit(lambda v, x: model.apply(v, x, train=False))


def jax_forward(network: Mapping[str, Any], *, folded: bool = False):
    """The jitted eval forward ``(variables, x) -> maps`` of a network description, one per network per process.
    ``folded``: the network without BatchNorms, for variables from ``jaxgrasp.models.fold.fold_batchnorm``."""
    return _jax_forward(json.dumps(network, sort_keys=True), bool(folded))


def torch_mirror(network: Mapping[str, Any], variables: Mapping[str, Any]):
    """The eval-mode torch mirror of ``network`` holding ``variables`` (what every format exports)."""
    from jaxgrasp.torch.convert import jax_to_torch
    from jaxgrasp.torch.networks import mirror

    net = mirror(network)
    net.load_state_dict(jax_to_torch(variables, network), strict=True)
    return net.eval()


def sample_input(spec: InputSpec, seed: int = 0) -> np.ndarray:
    """A (1, S, S, C) input for the parity check: synthetic scene ``seed`` (640x480 depth and RGB) cropped and
    normalised with the training transforms, so the network sees values like a real frame's (a trained net
    can answer noise with maps in the thousands, where float32 rounding alone exceeds 1e-4)."""
    scene = generate_sample(int(seed), 0)
    matrix = sample_matrix(crop_centre(scene.depth.shape, spec.crop_size), spec.crop_size, spec.input_size)
    size = (spec.input_size, spec.input_size)
    depth = warp_image(inpaint_depth(scene.depth), matrix, size) if "depth" in spec.channels else None
    rgb = warp_image(scene.rgb, matrix, size) if "rgb" in spec.channels else None
    return input_image(depth, rgb)[None]


def default_out(ckpt: str | os.PathLike, fmt: str) -> pathlib.Path:
    """Next to the checkpoint: checkpoints/cornell.ckpt -> checkpoints/cornell.safetensors (torch),
    cornell.torchscript.pt, cornell.onnx; pretrained:NAME -> NAME.safetensors in the working directory."""
    from jaxgrasp.pretrained import output_stem

    ckpt = output_stem(ckpt)
    stem = ckpt.name[: -len(".ckpt")] if ckpt.name.endswith(".ckpt") else ckpt.name
    return ckpt.parent / (stem + SUFFIXES[fmt])


def export_checkpoint(ckpt: str | os.PathLike, fmt: str = "torch", out: str | os.PathLike | None = None, *,
                      step: int | str | None = None, tolerance: float = TOLERANCE, seed: int = 0) -> ExportResult:
    """Write ``ckpt`` as ``fmt`` ('torch', 'torchscript', 'onnx') to ``out`` (default: `default_out`) and its
    sidecar, after the parity check; see the module docstring. A 'torch' export writes safetensors unless
    ``out`` ends in .pt/.pth."""
    from jaxgrasp.torch.networks import mirror_fields

    if fmt not in FORMATS:
        raise ExportError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
    checkpoint, spec, source = read_for_inference(ckpt, step)
    network, variables, resolved = checkpoint.network, checkpoint.variables, checkpoint.step
    model = models.build_network(network)
    out = pathlib.Path(out).absolute() if out is not None else default_out(ckpt, fmt)
    if out.is_dir():
        out = out / default_out(ckpt, fmt).name
    weights = _weights_kind(out) if fmt == "torch" else fmt
    names = list(models.output_names(model.head))
    sidecar = {
        "jaxgrasp_export": SIDECAR_VERSION, "format": fmt, "weights": weights, "file": out.name,
        "network": network, "mirror": mirror_fields(model), "outputs": names,
        "layout": "input (B, C, S, S) float32, channels as 'input.channels' (depth, then R, G, B); outputs NCHW "
                  "in the order of 'outputs'",
        "input": spec.to_dict(), "input_source": source,
        "decode": {"width_scale": WIDTH_SCALE, "threshold": 0.2,
                   "min_distance": decode_distance(spec.input_size, spec.crop_size)},
        "checkpoint": str(pathlib.Path(ckpt).absolute()), "step": resolved,
    }

    x = sample_input(spec, seed)
    reference = {k: np.asarray(v) for k, v in jax_forward(network)(variables, x).items()}
    net = torch_mirror(network, variables)

    out.parent.mkdir(parents=True, exist_ok=True)
    temps = [_temp_path(out), _temp_path(sidecar_path(out))]
    try:
        checked = _WRITERS[fmt](net, temps[0], sidecar)
        predict = predictor(fmt, temps[0], sidecar) if checked is None else torch_predict(net, names)
        diff, where = _max_abs_diff(reference, predict(x))
        what = checked or f"the written {fmt} file"
        if not diff <= tolerance:  # also catches NaN
            raise ParityError(f"{out}: parity check failed, nothing written: max |export - JAX| = {diff:.3g} on "
                              f"output '{where}' ({what}, synthetic scene {seed} at {spec.input_size} px), "
                              f"tolerance {tolerance:g}")
        sidecar["parity"] = {"max_abs_diff": diff, "tolerance": tolerance, "checked": what,
                             "input": f"jaxgrasp.data.synthetic.generate_sample({seed}, 0), prepared as 'input'",
                             "input_shape": list(x.shape)}
        temps[1].write_text(json.dumps(sidecar, indent=1))
        os.replace(temps[0], out)
        os.replace(temps[1], sidecar_path(out))
    finally:
        for temp in temps:
            temp.unlink(missing_ok=True)
    template = {"safetensors": TORCH_SNIPPET, "pt": TORCH_PT_SNIPPET, "torchscript": TORCHSCRIPT_SNIPPET,
                "onnx": ONNX_SNIPPET}[weights]
    snippet = template.format(sidecar=sidecar_path(out), weights=out, outputs=", ".join(names))
    return ExportResult(path=out, sidecar=sidecar_path(out), format=fmt, max_abs_diff=diff, tolerance=tolerance,
                        checked=what, input_spec=spec, input_source=source, step=resolved, network=network,
                        snippet=snippet)


def _weights_kind(out: pathlib.Path) -> str:
    kind = WEIGHT_SUFFIXES.get(out.suffix.lower())
    if kind is None:
        raise ExportError(f"{out}: a torch export's name must end in .safetensors (the default) or .pt/.pth "
                          f"(torch.save), not {out.suffix!r}")
    return kind


def _temp_path(final: pathlib.Path) -> pathlib.Path:
    """A fresh name beside ``final`` (same file system, so os.replace is atomic); the writer creates it."""
    return final.with_name(f".{final.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")


def _max_abs_diff(reference: Mapping[str, np.ndarray], got: Mapping[str, np.ndarray]) -> tuple[float, str]:
    if set(reference) != set(got):
        raise ParityError(f"parity check failed, nothing written: export outputs {sorted(got)} differ from the "
                          f"JAX model's {sorted(reference)}")
    worst, where = 0.0, ""
    for key, ref in reference.items():
        if np.shape(got[key]) != ref.shape:
            raise ParityError(f"parity check failed, nothing written: export output '{key}' has shape "
                              f"{np.shape(got[key])}, JAX gives {ref.shape}")
        diff = float(np.max(np.abs(np.asarray(got[key], np.float64) - ref)))
        if np.isnan(diff):
            return diff, key
        if diff > worst:
            worst, where = diff, key
    return worst, where


# ---------------------------------------------------------------------------------------- writers
# Each writes the model file to `path`; it returns None when the parity check should run that file, or a
# description of what it checks instead (ONNX without onnxruntime).


def _write_torch(net, path: pathlib.Path, sidecar: dict) -> None:
    import torch

    state = {k: v.detach().contiguous() for k, v in net.state_dict().items()}
    if sidecar["weights"] == "safetensors":
        from safetensors.torch import save_file

        save_file(state, os.fspath(path), metadata={"jaxgrasp": "torch mirror state_dict; see the .json sidecar"})
    else:
        torch.save(state, os.fspath(path))


def _write_torchscript(net, path: pathlib.Path, sidecar: dict) -> None:
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchScript's deprecation notices
        scripted = torch.jit.script(net)
        torch.jit.save(scripted, os.fspath(path), _extra_files={TORCHSCRIPT_EXTRA: json.dumps(sidecar)})


def _write_onnx(net, path: pathlib.Path, sidecar: dict) -> str | None:
    import torch

    spec = InputSpec.from_dict(sidecar["input"])
    names = sidecar["outputs"]
    dummy = torch.zeros(1, spec.in_channels, spec.input_size, spec.input_size)
    kwargs = dict(input_names=[ONNX_INPUT], output_names=names, opset_version=17,
                  dynamic_axes={n: {0: "batch"} for n in [ONNX_INPUT, *names]})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notice
        try:  # the TorchScript-based exporter: no onnxscript needed
            torch.onnx.export(net, (dummy,), os.fspath(path), dynamo=False, **kwargs)
        except TypeError:  # a torch without the dynamo switch has only that exporter
            torch.onnx.export(net, (dummy,), os.fspath(path), **kwargs)
    try:
        import onnx
    except ImportError:
        onnx = None
    if onnx is not None:
        onnx.checker.check_model(os.fspath(path))
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return ("the torch module that was exported; onnxruntime is not installed, so the .onnx file itself "
                "was not run (pip install 'jaxgrasp[onnx]')")
    return None


_WRITERS = {"torch": _write_torch, "torchscript": _write_torchscript, "onnx": _write_onnx}
