"""Models that ship inside the package, so that a fresh install can detect grasps offline.

Each model is one ``.npz`` file of its variables (``params/...`` and ``batch_stats/...`` leaves, no pickle)
next to this file, listed in ``MODELS`` with its sha256, the network it belongs to, the camera input it
expects and how it was trained and measured. ``pretrained:NAME`` is accepted wherever a command takes a
checkpoint directory: `jaxgrasp.checkpoint.pretrained_checkpoint` turns the file into an ordinary checkpoint
once, in the cache (``$JAXGRASP_CACHE``, default ``~/.cache/jaxgrasp``), after checking the sha256.

Each model also ships as ONNX exports (``NAME.onnx`` and, where it keeps its accuracy, ``NAME.int8.onnx``,
each with its ``.json`` sidecar), listed in ``exports`` with both sha256s: `verified_export` hands one to
`jaxgrasp.export_runtime`, so a robot PC with onnxruntime and no JAX runs a shipped model by name
(`jaxgrasp.detect.GraspDetector.pretrained`). ``python -m jaxgrasp.pretrained.build`` writes them from the
weights (JAX, torch and onnx needed) and prints their registry lines.

The input spec is in camera pixels: ``crop_size`` is the side of the square cut from a camera frame (a
Cornell crop is a 320 px window of the 640x480 photograph resized to 224, so the RGB model, trained on crops
with a 224 px crop, cuts 320 px from a frame).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import pathlib
from typing import Any, Mapping

import numpy as np

PREFIX = "pretrained:"
HERE = pathlib.Path(__file__).resolve().parent


class PretrainedError(ValueError):
    """An unknown model name, or a shipped file that is missing or fails its sha256 check."""


@dataclasses.dataclass(frozen=True)
class ShippedExport:
    """An export of a shipped model (next to this module), run by `runtime` (a key of RUNTIMES)."""

    runtime: str
    file: str
    sha256: str
    sidecar_sha256: str
    accuracy: Mapping[str, Any] = dataclasses.field(default_factory=dict)  # what it was measured to lose

    @property
    def path(self) -> pathlib.Path:
        return HERE / self.file

    @property
    def sidecar(self) -> pathlib.Path:
        return HERE / (self.file + ".json")


# The runtimes a shipped model runs on: jax (the .npz weights, needs the `train` extra), onnxruntime (the float32
# ONNX export) and onnxruntime-int8 (its static int8 quantisation, calibrated on real training frames).
RUNTIMES = ("jax", "onnxruntime", "onnxruntime-int8")


@dataclasses.dataclass(frozen=True)
class PretrainedModel:
    name: str
    file: str  # next to this module
    sha256: str
    network: Mapping[str, Any]  # jaxgrasp.models.describe()
    input: Mapping[str, Any]  # jaxgrasp.frames.InputSpec fields, crop_size in camera pixels
    training: Mapping[str, Any]  # the TrainConfig data fields it was trained with (crop_size in its data's pixels)
    training_data: str
    protocol: str
    accuracy: Mapping[str, Any]  # measured figures, with what they were measured on
    licence: str = "Apache-2.0 (this package)"
    licence_file: str | None = None
    exports: tuple[ShippedExport, ...] = ()

    @property
    def path(self) -> pathlib.Path:
        return HERE / self.file

    def export(self, runtime: str) -> ShippedExport | None:
        return next((e for e in self.exports if e.runtime == runtime), None)


MODELS: dict[str, PretrainedModel] = {m.name: m for m in (
    PretrainedModel(
        name="squeezenet-cornell-depth",
        file="squeezenet-cornell-depth.npz",
        sha256="94b560e8cd5ad855ac61dffb9ee055142fa65414281fc99709e0405172079ac0",
        network={"name": "squeezenet", "options": {"in_channels": 1, "head": "regression", "head_features": 4}},
        input={"channels": ["depth"], "input_size": 300, "crop_size": 300, "crop": "centre"},
        training={"dataset": "cornell", "use_depth": True, "use_rgb": False, "input_size": 300, "crop_size": 300,
                  "crop": "centre"},
        training_data="real Cornell depth (the authors' training; their file "
                      "squeezenet_cornell_epoch_44_iou_0.81_statedict.pt)",
        protocol="the authors' own validation split (0.81 IoU accuracy, as their file name says); not re-measured "
                 "here beyond a sanity check on two real Cornell frames",
        accuracy={"authors_val_iou_accuracy": 0.81},
        licence="BSD-3-Clause, Copyright (c) 2018 Douglas Morrison, ACRV, QUT",
        licence_file="LICENSE-squeezenet-cornell-depth.txt",
        exports=(
            ShippedExport(runtime="onnxruntime", file="squeezenet-cornell-depth.onnx",
                          sha256="42912f1d752aa11d566b5add1235b4169ed0576770451917ba82e0ea00bcfe06",
                          sidecar_sha256="6228c5adda392abfe206160166202fc9aac852f20982427c93348135d8e04c66",
                          accuracy={"parity_max_abs_diff": 3.6e-06}),
            # no int8 export: there is no real depth validation set here to show what it would lose
        ),
    ),
    PretrainedModel(
        name="cbam-aspp-squeezenet-cornell-rgb",
        file="cbam-aspp-squeezenet-cornell-rgb.npz",
        sha256="bad15d63dd3b75afc4c5160894cdea65a958c0a5753b7abba6bc52711941cdb8",
        network={"name": "cbam-aspp-squeezenet",
                 "options": {"in_channels": 3, "head": "classification", "head_features": 32, "cbam_reduction": 16,
                             "aspp_rates": [6, 12, 18], "aspp_placement": "conv10", "aspp_channels": 32}},
        input={"channels": ["rgb"], "input_size": 128, "crop_size": 320, "crop": "centre"},
        training={"dataset": "cornell-crops", "use_depth": False, "use_rgb": True, "input_size": 128,
                  "crop_size": 224, "crop": "centre"},
        training_data="real Cornell RGB crops (../shared/data/real/cornell-crops-train): the 1,888 crops of 472 "
                      "source photographs in the train part of a by-source 0.8 split (seed 0)",
        protocol="python -m train.pretrain --recipe cornell-crops (10 epochs x 236 batches of 8 = 18,880 samples, "
                 "128 px input, 224 px crop); the last step, scored on the 469 labelled crops of the other 118 "
                 "sources (the run's validation split, never trained on), decoded on the class head's grasp "
                 "probability (jaxgrasp.decode; 0.838 top-1 on its regressed quality map, the decoder before "
                 "2026-12-18)",
        accuracy={"val_top1": 0.864, "val_top5": 0.904, "val_top1_angle_ok": 0.979, "val_top1_place_ok": 0.887,
                  "val_crops": 469, "val_sources": 118, "training_samples": 18880},
        exports=(
            ShippedExport(runtime="onnxruntime", file="cbam-aspp-squeezenet-cornell-rgb.onnx",
                          sha256="82ade91d44082bf883dbb9b364130c85197d37e92e7d1d54c52f08a54740cadb",
                          sidecar_sha256="c3c7867738cebcedadb02b94df11436e5941664465d9b75509ab755aefd6ec79",
                          accuracy={"val_top1": 0.864, "val_top5": 0.904, "same_best_grasp_as_jax": "469/469 crops",
                                    "parity_max_abs_diff": 5.7e-06}),
            # int8 (jaxgrasp.pretrained.build.quantize_int8): 0.2 points of top-1 lost, within the 0.5-point
            # budget (INT8_BUDGET); half the size, not faster than float32 on the AMD EPYC measured (docs/runtimes.md)
            ShippedExport(runtime="onnxruntime-int8", file="cbam-aspp-squeezenet-cornell-rgb.int8.onnx",
                          sha256="c199dc788a8d2d0eedbb740e05235167745efd15374a89cc9245d91aeb03daca",
                          sidecar_sha256="679c2ea8b6bace8b8f41ebcd17b26046841eb00fd56aa49e3b6b333ad5368919",
                          accuracy={"val_top1": 0.861, "val_top5": 0.906, "val_top1_points_vs_float32": -0.2,
                                    "same_verdict_as_float32": "458/469 crops",
                                    "best_grasp_moved_over_half_a_pixel": "104/469 crops"}),
        ),
    ),
    PretrainedModel(
        name="cbam-aspp-squeezenet-x3-cornell-rgb",
        file="cbam-aspp-squeezenet-x3-cornell-rgb.npz",
        sha256="8925b288d9f46e72342a0ef910c90329e263713011f31b020970cbe594aa6a70",
        network={"name": "cbam-aspp-squeezenet",
                 "options": {"in_channels": 3, "head": "classification", "head_features": 32, "cbam_reduction": 16,
                             "aspp_rates": [6, 12, 18], "aspp_placement": "conv10", "aspp_channels": 32,
                             "members": 3}},
        input={"channels": ["rgb"], "input_size": 128, "crop_size": 320, "crop": "centre"},
        training={"dataset": "cornell-crops", "use_depth": False, "use_rgb": True, "input_size": 128,
                  "crop_size": 224, "crop": "centre"},
        training_data="real Cornell RGB crops (../shared/data/real/cornell-crops-train): the 1,652 crops of 413 "
                      "source photographs in the train part of a by-source 0.7/0.15/0.15 split written before "
                      "training (docs/results/real/ensemble/split.json, split seed 1)",
        protocol="an ensemble of 3 runs of python -m train.pretrain --recipe cornell-crops (seeds 0, 1, 2; 18,880 "
                 "samples each, 128 px input, 224 px crop), each checkpoint chosen on the split's val part (352 "
                 "crops of 88 sources), joined by python -m train.ensemble (the members' maps averaged); scored "
                 "once on the split's test part (356 crops of 89 other sources), decoded on the grasp probability "
                 "(python -m benchmarks.ensemble_real)",
        # test_top1_interval_95: a bootstrap over the 89 test photographs (jaxgrasp.training.intervals); the same
        # recipe with 4 seeds on another split scored 0.840 (docs/real-crops.md)
        accuracy={"test_top1": 0.896, "test_top1_interval_95": [0.846, 0.941], "test_top5": 0.924,
                  "test_top1_angle_ok": 0.992, "test_top1_place_ok": 0.921,
                  "test_top1_flip_average": 0.893, "val_top1": 0.804, "val_top1_flip_average": 0.827,
                  "test_crops": 356, "test_sources": 89, "val_crops": 352, "members": 3,
                  "member_test_top1": [0.885, 0.860, 0.857], "training_samples": 3 * 18880,
                  "training_wall_minutes": 87, "training_machine": "2-core AMD EPYC, the 3 members at once",
                  "flip_average_in_figure": False, "ensemble_in_figure": True},
        exports=(
            # one ONNX file holding the 3 members and their averaging; no int8 export (its float-kept layers are
            # chosen for one network, and the int8 file of the single model was not faster: docs/runtimes.md)
            ShippedExport(runtime="onnxruntime", file="cbam-aspp-squeezenet-x3-cornell-rgb.onnx",
                          sha256="7edd9ee1a40bf7241e15a5005012a98498a929743784c9b43a94e2666e5905bf",
                          sidecar_sha256="6e30f8c33ab697555ec64a338d66ae1f696c9e200f11c928662c7cab0969a848",
                          accuracy={"parity_max_abs_diff": 2.5e-05}),
        ),
    ),
)}


def names() -> list[str]:
    return sorted(MODELS)


def name_of(value: str | os.PathLike) -> str | None:
    """NAME of a 'pretrained:NAME' reference; None for anything else (a checkpoint directory)."""
    value = os.fspath(value)
    return value[len(PREFIX):] if value.startswith(PREFIX) else None


def reference(name: str) -> str:
    """'pretrained:NAME', whether or not `name` carries the prefix."""
    return PREFIX + name.removeprefix(PREFIX)


def findable(value: str | os.PathLike) -> bool:
    """What a checkpoint flag takes: a shipped model's reference or an existing directory (checked before
    JAX starts, so a typo fails at once)."""
    return name_of(value) is not None or pathlib.Path(value).is_dir()


def output_stem(value: str | os.PathLike) -> pathlib.Path:
    """What files made from a checkpoint are named after: the checkpoint directory, or for a shipped model
    its name in the working directory (the package's folder may not be writable)."""
    name = name_of(value)
    return pathlib.Path(value if name is None else name).absolute()


def get(name: str) -> PretrainedModel:
    """The registry entry of `name` (with or without the 'pretrained:' prefix)."""
    name = name.removeprefix(PREFIX)
    try:
        return MODELS[name]
    except KeyError:
        raise PretrainedError(f"no pretrained model {name!r}; the package ships {', '.join(names())}") from None


def sha256_of(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def verified_path(name: str) -> pathlib.Path:
    """The model's file, after checking that it exists and that its sha256 is the registry's."""
    model = get(name)
    if not model.path.is_file():
        raise PretrainedError(f"{model.path}: the file of pretrained model {model.name!r} is missing from the install")
    actual = sha256_of(model.path)
    if actual != model.sha256:
        raise PretrainedError(f"{model.path}: sha256 {actual} is not the registry's {model.sha256} for "
                              f"{model.name!r}: the file is damaged or was replaced")
    return model.path


def verified_export(name: str, runtime: str = "onnxruntime") -> pathlib.Path:
    """The model file of a shipped export, after checking it and its sidecar against the registry's sha256s."""
    model = get(name)
    entry = model.export(runtime)
    if entry is None:
        shipped = ", ".join(e.runtime for e in model.exports) or "none"
        raise PretrainedError(f"pretrained model {model.name!r} ships no {runtime} export (it ships: {shipped})")
    for path, expected in ((entry.path, entry.sha256), (entry.sidecar, entry.sidecar_sha256)):
        if not path.is_file():
            raise PretrainedError(f"{path}: the {runtime} export of pretrained model {model.name!r} is missing from "
                                  f"the install")
        actual = sha256_of(path)
        if actual != expected:
            raise PretrainedError(f"{path}: sha256 {actual} is not the registry's {expected} for the {runtime} "
                                  f"export of {model.name!r}: the file is damaged or was replaced")
    return entry.path


# Fastest first, as benchmarks/inference.py --runtimes measured the shipped models frame after frame (the network
# 1.3x faster on JAX folded than on ONNX Runtime, each runtime in a process of its own; docs/runtimes.md); ONNX
# Runtime starts faster (no compile: 0.1 s against 1.5-3.4 s) and is what a robot install has. "auto" takes the
# first one installed.
FASTEST_FIRST = ("jax", "onnxruntime")
RUNTIME_MODULES = {"jax": "jax", "onnxruntime": "onnxruntime", "onnxruntime-int8": "onnxruntime"}


def installed(runtime: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(RUNTIME_MODULES[runtime]) is not None
    except (ImportError, ValueError):  # a finder that refuses the name (tests/without_jax.py), a broken install
        return False


def pick_runtime(name: str, runtime: str = "auto") -> str:
    """The runtime to run a shipped model on: `runtime` itself when it is one (checked: shipped and
    installed), else the fastest of FASTEST_FIRST that this install has and the model ships."""
    model = get(name)
    if runtime != "auto":
        if runtime not in RUNTIMES:
            raise PretrainedError(f"unknown runtime {runtime!r}; expected auto or one of {', '.join(RUNTIMES)}")
        if runtime != "jax" and model.export(runtime) is None:
            verified_export(name, runtime)  # raises, naming what the model ships
        if not installed(runtime):
            extra = "train" if runtime == "jax" else "onnxruntime"
            raise PretrainedError(f"runtime {runtime} is not installed: pip install 'jaxgrasp[{extra}]'")
        return runtime
    for candidate in FASTEST_FIRST:
        if (candidate == "jax" or model.export(candidate) is not None) and installed(candidate):
            return candidate
    raise PretrainedError(f"pretrained model {model.name!r} needs onnxruntime (pip install 'jaxgrasp[onnxruntime]', "
                          f"what a robot PC needs) or JAX (pip install 'jaxgrasp[train]'); this install has neither")


def load_variables(name: str) -> tuple[PretrainedModel, dict]:
    """(registry entry, variables {'params', 'batch_stats'} as numpy arrays), sha256 checked."""
    from jaxgrasp.paths import unflatten

    path = verified_path(name)
    with np.load(path, allow_pickle=False) as data:
        flat = {key: np.asarray(data[key]) for key in data.files}
    return get(name), unflatten(flat)


def pack(variables: Mapping[str, Any], out: str | os.PathLike) -> str:
    """Write variables as a model file (what ships next to this module); returns its sha256."""
    from jaxgrasp.paths import flatten

    flat = {path: np.asarray(value) for path, value in flatten(variables).items()}
    out = pathlib.Path(out)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(tmp, **flat)
    os.replace(tmp, out)
    return sha256_of(out)


def cache_root() -> pathlib.Path:
    return pathlib.Path(os.environ.get("JAXGRASP_CACHE", pathlib.Path.home() / ".cache" / "jaxgrasp")).expanduser()


def checkpoint_config(model: PretrainedModel) -> dict:
    """The training configuration stored with the model's cache checkpoint: what evaluation and fine-tuning
    read (data flags in the training data's pixels; frames use `input`, in camera pixels)."""
    return {"network": model.network["name"], "head": model.network["options"].get("head", "regression"),
            **dict(model.training), "pretrained": model.name}
