"""Loading and running an export of `jaxgrasp.export` without JAX: the robot side of an export.

An export is one model file (a torch mirror's state_dict as safetensors or .pt, a TorchScript module, or an
ONNX model) plus a JSON sidecar at ``<file>.json`` that records the network (its description and the torch
mirror's constructor fields), the output order and the input spec of training (channels, input_size,
crop_size, crop policy, normalisation), so that the robot preprocesses exactly as training did
(`jaxgrasp.frames`, `jaxgrasp.detect.GraspDetector.from_export`).

This module imports neither JAX nor any package that needs it (a test hides jax, flax, optax, orbax and
grain and imports it); torch, safetensors and onnxruntime are imported when a format needs them, so an ONNX
export runs with onnxruntime alone.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import warnings
from typing import Any, Callable, Mapping

import numpy as np

FORMATS = ("torch", "torchscript", "onnx")
SUFFIXES = {"torch": ".safetensors", "torchscript": ".torchscript.pt", "onnx": ".onnx"}
SIDECAR_VERSION = 1
ONNX_INPUT = "image"
TORCHSCRIPT_EXTRA = "jaxgrasp.json"  # the sidecar, embedded too, so torch.jit.load alone recovers it

Predict = Callable[[np.ndarray], dict[str, np.ndarray]]  # (B, S, S, C) float32 -> dict of (B, S, S, k) maps


class ExportError(ValueError):
    """An export that cannot be written or read (format, path, a missing sidecar or package)."""


@dataclasses.dataclass(frozen=True)
class ExportedModel:
    """A loaded export: ``predict`` maps an NHWC float32 batch to jaxgrasp's dict of NHWC maps."""

    path: pathlib.Path
    format: str
    sidecar: dict
    predict: Predict


def sidecar_path(path: str | os.PathLike) -> pathlib.Path:
    """Where the JSON sidecar of the export at ``path`` lives: ``<path>.json``."""
    path = pathlib.Path(path)
    return path.with_name(path.name + ".json")


def torch_predict(module, names) -> Predict:
    """``predict`` of a torch module whose forward returns NCHW maps in the order of ``names``."""
    import torch

    def predict(x: np.ndarray) -> dict[str, np.ndarray]:
        inp = torch.from_numpy(np.ascontiguousarray(np.asarray(x, np.float32).transpose(0, 3, 1, 2)))
        with torch.no_grad():
            outs = module(inp)
        return {k: v.numpy().transpose(0, 2, 3, 1) for k, v in zip(names, outs)}

    return predict


def predictor(fmt: str, path: pathlib.Path, sidecar: Mapping[str, Any]) -> Predict:
    """``predict`` of the ``fmt`` model file at ``path``, whose sidecar is ``sidecar``."""
    names = list(sidecar["outputs"])
    if fmt == "torch":
        import torch

        from jaxgrasp.torch.networks import from_config

        if sidecar["weights"] == "safetensors":
            from safetensors.torch import load_file

            state = load_file(os.fspath(path))
        else:
            state = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
        net = from_config(sidecar)
        net.load_state_dict(state, strict=True)
        return torch_predict(net.eval(), names)
    if fmt == "torchscript":
        import torch

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit.load's deprecation notice
            module = torch.jit.load(os.fspath(path), map_location="cpu")
        return torch_predict(module.eval(), names)
    if fmt == "onnx":
        try:
            import onnxruntime
        except ImportError:
            raise ExportError(f"{path}: running an ONNX export needs onnxruntime: pip install 'jaxgrasp[onnx]'"
                              ) from None
        session = onnxruntime.InferenceSession(os.fspath(path), providers=["CPUExecutionProvider"])

        def predict(x: np.ndarray) -> dict[str, np.ndarray]:
            inp = np.ascontiguousarray(np.asarray(x, np.float32).transpose(0, 3, 1, 2))
            outs = session.run(names, {ONNX_INPUT: inp})
            return {k: v.transpose(0, 2, 3, 1) for k, v in zip(names, outs)}

        return predict
    raise ExportError(f"{path}: unknown export format {fmt!r}; expected one of {', '.join(FORMATS)}")


def read_sidecar(path: str | os.PathLike) -> dict:
    """The JSON sidecar of an export (``<file>.json``; for TorchScript also the copy inside the file), checked:
    a missing, unreadable (not JSON, truncated, not an object) or other-version sidecar is one `ExportError`
    naming the file and what is wrong."""
    path = pathlib.Path(path)
    side = sidecar_path(path)
    if side.is_file():
        try:
            data = json.loads(side.read_bytes().decode("utf-8"))
        except (OSError, ValueError) as exc:  # ValueError: JSONDecodeError and UnicodeDecodeError
            raise ExportError(f"{side}: export sidecar is not readable JSON, it may be truncated or corrupt "
                              f"({exc}); write the export again with python -m train.export") from exc
        where = side
    else:
        data = _embedded_sidecar(path)
        if data is None:
            raise ExportError(f"{path}: no sidecar {side.name} beside it; it records the network and the input "
                              f"spec the export needs (write exports with python -m train.export)")
        where = f"{path} (its embedded {TORCHSCRIPT_EXTRA})"
    _check_sidecar(data, where)
    return data


SIDECAR_KEYS = ("format", "outputs", "input")  # what every reader of a sidecar needs beyond its version


def _check_sidecar(data: Any, where) -> None:
    if not isinstance(data, dict):
        raise ExportError(f"{where}: export sidecar must be a JSON object, got {type(data).__name__}")
    if "jaxgrasp_export" not in data:
        raise ExportError(f"{where}: not a jaxgrasp export sidecar (no 'jaxgrasp_export' version field)")
    version = data["jaxgrasp_export"]
    if version != SIDECAR_VERSION:
        raise ExportError(f"{where}: export sidecar version {version!r}, but this jaxgrasp reads version "
                          f"{SIDECAR_VERSION}; write the export again with this version (python -m train.export)")
    missing = [k for k in SIDECAR_KEYS if k not in data]
    if missing:
        raise ExportError(f"{where}: export sidecar lacks {', '.join(map(repr, missing))}")
    if data["format"] not in FORMATS:
        raise ExportError(f"{where}: unknown export format {data['format']!r} in the sidecar; expected one of "
                          f"{', '.join(FORMATS)}")
    from jaxgrasp.frames import InputSpec

    try:
        InputSpec.from_dict(data["input"])
    except (ValueError, TypeError, AttributeError) as exc:
        raise ExportError(f"{where}: the sidecar's input spec {data['input']!r} is not one: {exc}") from exc


def _embedded_sidecar(path: pathlib.Path) -> dict | None:
    if not path.is_file() or path.suffix == ".onnx":
        return None
    try:
        import torch

        extra = {TORCHSCRIPT_EXTRA: ""}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.jit.load(os.fspath(path), map_location="cpu", _extra_files=extra)
    except Exception:  # not a TorchScript archive (or no torch to read one)
        return None
    text = extra[TORCHSCRIPT_EXTRA]
    if not text:
        return None
    try:
        return json.loads(text)
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
        raise ExportError(f"{path}: the sidecar embedded in this TorchScript file ({TORCHSCRIPT_EXTRA}) is not "
                          f"readable JSON ({exc}); write the export again with python -m train.export") from exc


def load_export(path: str | os.PathLike) -> ExportedModel:
    """An export of `export_checkpoint` ready to run: torch (or onnxruntime) and numpy only, no JAX."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: no such export file (write one with python -m train.export)")
    sidecar = read_sidecar(path)
    return ExportedModel(path=path, format=sidecar["format"], sidecar=sidecar,
                         predict=predictor(sidecar["format"], path, sidecar))
