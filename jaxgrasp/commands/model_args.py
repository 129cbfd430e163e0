"""The model flags that the robot-side commands share (predict, ros_bag, live; the ROS 2 node takes the same
as parameters), and the one helper that builds their `GraspDetector`.

    add_model_arguments(parser)                # --ckpt DIR | --export FILE | --pretrained NAME, --runtime,
                                               # --threshold, --flip-average
    detector = build_detector(model_choice(args))

One source at a time: an export of `train.export` (torch, TorchScript or ONNX: runs without JAX), a
checkpoint directory (runs the JAX model; the default, `checkpoints/cornell.ckpt`, when none is given) or a
model shipped in the package (`jaxgrasp.pretrained`; `--ckpt pretrained:NAME` is the same), which runs on
--runtime: by default the fastest one installed (JAX, else ONNX Runtime on its shipped export).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib

from jaxgrasp.pretrained import RUNTIMES, findable, name_of, names

DEFAULT_CKPT = "checkpoints/cornell.ckpt"
SOURCES = {
    "ckpt": "checkpoint directory, run with JAX (pip install 'jaxgrasp[train]'; default: %s)" % DEFAULT_CKPT,
    "export": "an export of python -m train.export (.safetensors / .torchscript.pt / .onnx), run without JAX",
    "pretrained": "a model shipped with the package, run on --runtime: %s" % ", ".join(names()),
}
RUNTIME_CHOICES = ("auto", *RUNTIMES)
DEFAULT_THRESHOLD = 0.2  # GraspDetector's: GG-CNN's quality floor of a peak; a probability on a calibrated model
TRAINING_STACK = ("jax", "jaxlib", "flax", "optax", "orbax", "grain")


class ModelError(ValueError):
    """A model that cannot be loaded as asked; the text says what to do instead."""


@dataclasses.dataclass(frozen=True)
class ModelChoice:
    ckpt: str | None = None
    export: str | None = None
    pretrained: str | None = None
    threshold: float = DEFAULT_THRESHOLD
    flip_average: bool = False
    runtime: str = "auto"

    @property
    def source(self) -> tuple[str, str]:
        """(kind, value) of the chosen source; the default checkpoint when none was given."""
        given = [(k, getattr(self, k)) for k in SOURCES if getattr(self, k) is not None]
        if len(given) > 1:
            raise ModelError(f"choose one model source, got {' and '.join('--' + k for k, _ in given)}")
        return given[0] if given else ("ckpt", DEFAULT_CKPT)

    @property
    def path(self) -> pathlib.Path:
        return pathlib.Path(self.source[1])


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """--ckpt / --export / --pretrained (mutually exclusive), --threshold and --flip-average."""
    group = parser.add_argument_group("model (one of)")
    exclusive = group.add_mutually_exclusive_group()
    for name, help_text in SOURCES.items():
        exclusive.add_argument(f"--{name}", default=None, help=help_text)
    group.add_argument("--runtime", choices=RUNTIME_CHOICES, default="auto",
                       help="what runs a shipped model (--pretrained): auto (default: the fastest installed, "
                            "jax then onnxruntime), jax, onnxruntime (its shipped ONNX export, no JAX needed)")
    group.add_argument("--threshold", type=float, default=DEFAULT_THRESHOLD,
                       help="floor of a grasp's quality (default: %(default)s): for a calibrated shipped model "
                            "(cbam-aspp-squeezenet-cornell-rgb) its probability of being right by the rectangle "
                            "metric, else the smoothed quality map's value; --threshold=-inf keeps every peak")
    group.add_argument("--flip-average", action="store_true",
                       help="decode the average of the frame's maps and its mirror image's: two forward passes, "
                            "better placed grasps on the real crops (docs/real-crops.md)")


def model_choice(args: argparse.Namespace) -> ModelChoice:
    return ModelChoice(**{k: getattr(args, k) for k in SOURCES}, threshold=args.threshold,
                       flip_average=args.flip_average, runtime=getattr(args, "runtime", "auto"))


def build_detector(choice: ModelChoice, **settings):
    """The GraspDetector of a model choice (settings: GraspDetector fields such as min_distance)."""
    from jaxgrasp.detect import GraspDetector
    from jaxgrasp.pretrained import PretrainedError

    kind, value = choice.source
    settings = dict(settings, threshold=choice.threshold, flip_average=choice.flip_average)
    if kind == "ckpt" and name_of(value) is not None:
        kind, value = "pretrained", name_of(value)
    if kind == "pretrained":
        try:
            return GraspDetector.pretrained(value, runtime=choice.runtime, **settings)
        except PretrainedError as exc:
            raise ModelError(str(exc)) from None
    if choice.runtime != "auto":
        raise ModelError(f"--runtime {choice.runtime} chooses what runs a shipped model (--pretrained NAME); "
                         f"--{kind} {value} runs as its file says")
    if kind == "export":
        if not pathlib.Path(value).is_file():
            raise ModelError(f"{value}: no such export file; write one with python -m train.export --ckpt DIR "
                             f"--format onnx (or torch / torchscript)")
        return GraspDetector.from_export(value, **settings)
    if kind == "ckpt":
        if not findable(value):
            raise ModelError(f"{value}: no such checkpoint directory. Train one with `python -m train.pretrain` "
                             f"(writes {DEFAULT_CKPT}), or pass --ckpt DIR or --export FILE")
        try:
            return GraspDetector.from_checkpoint(value, **settings)
        except ModuleNotFoundError as exc:
            if (exc.name or "").split(".")[0] not in TRAINING_STACK:
                raise
            raise ModelError(f"--ckpt {value} runs the JAX model, and this install has no {exc.name} (a robot-PC "
                             f"install): pass --export FILE (python -m train.export on a training machine), or "
                             f"pip install 'jaxgrasp[train]'") from None
    raise ModelError(f"unknown model source {kind!r}")  # pragma: no cover - SOURCES and this function agree
