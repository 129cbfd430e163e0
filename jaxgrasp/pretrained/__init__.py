"""Models that ship inside the package, so that a fresh install can detect grasps offline.

Each model is one ``.npz`` file of its variables (``params/...`` and ``batch_stats/...`` leaves, no pickle)
next to this file, listed in ``MODELS`` with its sha256, the network it belongs to, the camera input it
expects and how it was trained and measured. ``pretrained:NAME`` is accepted wherever a command takes a
checkpoint directory: `jaxgrasp.checkpoint.pretrained_checkpoint` turns the file into an ordinary checkpoint
once, in the cache (``$JAXGRASP_CACHE``, default ``~/.cache/jaxgrasp``), after checking the sha256.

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

    @property
    def path(self) -> pathlib.Path:
        return HERE / self.file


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
