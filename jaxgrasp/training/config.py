"""Run configuration: one frozen dataclass, one command-line flag per field.

`train.pretrain` and `train.finetune` build a `TrainConfig` from their flags (each field's `help` is its
`--help` text) and hand it to the one training loop; they differ only in defaults (fine-tuning sets
`init`, `freeze` and `reinit`, see `jaxgrasp.transfer` for the patterns).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import typing
from dataclasses import dataclass, field

from jaxgrasp.data.config import CROP_POLICIES, ROTATE_MODES, PipelineConfig, input_channels


def _f(default, help: str, **kw):
    return field(default=default, metadata={"help": help, **kw})


# Crops of one photograph are views of one scene: splitting them image-wise leaks (docs/results.md).
DEFAULT_SPLIT_KINDS = {"cornell-crops": "object"}
DEFAULT_CACHE = pathlib.Path(os.environ.get("JAXGRASP_CACHE", pathlib.Path.home() / ".cache" / "jaxgrasp"))


@dataclass(frozen=True)
class TrainConfig:
    recipe: str | None = _f(None, "named defaults for one kind of data, which other flags still override: "
                                  "cornell-crops (real RGB crops; jaxgrasp/training/recipes.py)")
    # data
    dataset: str = _f("synthetic", "data set format: synthetic (generated once into --cache-dir), cornell, "
                                   "jacquard or cornell-crops")
    dataset_path: str | None = _f(None, "root folder of the data set (not needed for synthetic)")
    synthetic_count: int = _f(300, "scenes to generate when --dataset synthetic")
    synthetic_multi: bool = _f(False, "generate multi-object scenes when --dataset synthetic")
    synthetic_seed: int = _f(0, "seed of the generated data set (fixed, like a real data set, across --seed)")
    cache_dir: str = _f(str(DEFAULT_CACHE), "where generated data sets are cached (env JAXGRASP_CACHE)")
    use_depth: bool = _f(True, "feed the depth channel")
    use_rgb: bool = _f(False, "feed the RGB channels")
    input_size: int = _f(128, "side in pixels of the network input")
    crop_size: int = _f(300, "side of the square crop taken from the camera frame, resized to --input-size "
                             "(--dataset cornell-crops without a recipe: 224, its frames)")
    crop: str = _f("centre", f"evaluation crop: {' or '.join(CROP_POLICIES)} (label-centre is GG-CNN's; it leaks "
                             "the label position)")
    split: float = _f(0.8, "fraction of samples for training; the rest is validation")
    split_kind: str | None = _f(None, "image-wise or object-wise split (image|object); object-wise keeps all "
                                      "crops of one cornell-crops source photograph in one split (image-wise "
                                      "validates on rotated copies of training photographs)",
                                default_note="object for cornell-crops, image otherwise")
    ds_rotate: float = _f(0.0, "shift the start of the split by this fraction of the data set (GG-CNN's "
                               "--ds-rotate, for cross-validation folds)")
    split_file: str | None = _f(None, "JSON split to use (written by an earlier run); default: make one and save it")
    rotate: str = _f("90", f"training rotation augmentation: {', '.join(ROTATE_MODES)} (90: multiples of 90 degrees)")
    max_rotation_deg: float = _f(180.0, "largest random rotation, degrees")
    zoom: float = _f(1.0, "smallest random zoom factor (1.0 disables zoom)")
    flip: bool = _f(True, "random horizontal and vertical flips")
    contrast: float = _f(0.0, "RGB contrast jitter: factor uniform in [1 - c, 1 + c]")
    saturation: float = _f(0.0, "RGB saturation jitter: factor uniform in [1 - s, 1 + s]")
    colour: float = _f(0.0, "RGB white-balance jitter: each channel's gain uniform in [1 - c, 1 + c]")
    noise_std: float = _f(0.0, "Gaussian noise added to the normalised input (training only)")
    num_workers: int = _f(0, "grain worker processes (0: load in the main process)")
    # model and optimisation
    network: str = _f("cbam-aspp-squeezenet", "squeezenet, cbam-squeezenet or cbam-aspp-squeezenet")
    head: str = _f("classification", "classification (the paper's 18 ten-degree angle classes + background) or "
                                     "regression (GG-CNN's cos/sin 2θ maps)")
    head_features: int = _f(32, "channels of conv10, the map the output heads read (the authors' SqueezeNet: 4, "
                                "too few for the 19 angle logits); with --init, the checkpoint's")
    loss: str = _f("mse", "mse (the authors') or smooth_l1 (GR-ConvNet's)")
    grasp_weight: float = _f(40.0, "weight of grasp pixels (target quality > 0) against background ones in the "
                                   "angle and width loss terms; 1 is the authors' unweighted loss (see "
                                   "jaxgrasp.models.losses)")
    batch_size: int = _f(4, "global batch size (split over the devices)")
    epochs: int = _f(10, "epochs to train")
    batches_per_epoch: int = _f(130, "training batches per epoch")
    val_batches: int = _f(50, "validation batches per epoch at most")
    lr: float = _f(3e-3, "peak learning rate (Adam)")
    lr_schedule: str = _f("cosine", "constant or cosine (warm-up then cosine decay to 1% of --lr)")
    warmup_steps: int = _f(50, "linear warm-up steps for the cosine schedule")
    weight_decay: float = _f(0.0, "decoupled weight decay (AdamW) when > 0")
    top_k: int = _f(5, "k of the top-k accuracy: grasps decoded per image (also for the per-object metrics)")
    iou_threshold: float = _f(0.25, "IoU a predicted rectangle must exceed (strictly) against a true one to count as "
                                    "correct, with the angle within 30 degrees (the rectangle metric)")
    seed: int = _f(0, "seed for initialisation, split and augmentation")
    num_devices: int | None = _f(None, "devices in the data-parallel mesh (default: all)")
    # transfer (jaxgrasp.transfer: presets backbone, early, head, none, all, or regular expressions over parameter
    # paths inside their collection, such as fire2/squeeze/conv/kernel; 'fire2' selects all of fire2)
    init: str | None = _f(None, "checkpoint directory to start from (from train.pretrain or train.import_torch, or "
                                "pretrained:NAME, a model shipped with the package; "
                                "its best step, else its latest); none: a fresh init")
    freeze: tuple[str, ...] = _f((), "parameters (and BatchNorm statistics) not to train: presets or patterns; "
                                     "frozen BatchNorms use their running statistics", nargs="+")
    reinit: tuple[str, ...] = _f((), "leaves of --init not to load but to initialise afresh: presets or patterns",
                                 nargs="+")
    unfreeze_after: int | None = _f(None, "after this many epochs the --freeze parameters train too (fresh Adam "
                                          "state; BatchNorms back on batch statistics); none: never")
    # output
    outdir: str = _f("checkpoints", "where checkpoints go")
    ckpt_name: str = _f("cornell.ckpt", "checkpoint directory name under --outdir")
    logdir: str | None = _f(None, "metrics, TensorBoard events and curves (default: <outdir>/<ckpt-name>.logs)")
    keep_best: int = _f(3, "checkpoints kept by validation accuracy (the latest is always kept)")
    resume: bool = _f(False, "continue the run found in <outdir>/<ckpt-name> (an error when there is none)")
    resume_or_start: bool = _f(False, "continue the run found in <outdir>/<ckpt-name>, or start one when there is "
                                      "none (for a job that a scheduler restarts after preemption)")
    max_bad_fraction: float = _f(0.1, "stop when more than this fraction of samples fails to load")
    progress: bool = _f(True, "show a progress bar")

    @property
    def in_channels(self) -> int:
        return input_channels(self.use_depth, self.use_rgb)

    @property
    def split_by(self) -> str:
        """The split kind this run uses: `split_kind`, else the data set's default (DEFAULT_SPLIT_KINDS)."""
        return self.split_kind or DEFAULT_SPLIT_KINDS.get(self.dataset, "image")

    @property
    def ckpt_dir(self) -> pathlib.Path:
        return pathlib.Path(self.outdir).absolute() / self.ckpt_name

    @property
    def log_dir(self) -> pathlib.Path:
        return pathlib.Path(self.logdir).absolute() if self.logdir else self.ckpt_dir.with_suffix(".logs")

    def loss_fn(self):
        """`grasp_loss` with this run's options bound: what the train and eval steps minimise and report."""
        import functools

        from jaxgrasp.models.losses import grasp_loss

        return functools.partial(grasp_loss, kind=self.loss, grasp_weight=self.grasp_weight)

    def validate(self) -> "TrainConfig":
        for flag, value in (("--lr", self.lr), ("--epochs", self.epochs),
                            ("--batches-per-epoch", self.batches_per_epoch), ("--batch-size", self.batch_size),
                            ("--input-size", self.input_size), ("--crop-size", self.crop_size),
                            ("--val-batches", self.val_batches), ("--top-k", self.top_k)):
            if not value > 0:
                raise ValueError(f"{flag} must be > 0, got {value}")
        if self.input_size < 8:
            raise ValueError(f"--input-size must be at least 8 (the networks pool three times by 2), got "
                             f"{self.input_size}")
        if self.warmup_steps < 0 or self.weight_decay < 0 or self.keep_best < 1:
            raise ValueError("--warmup-steps and --weight-decay must be >= 0 and --keep-best >= 1, got "
                             f"{self.warmup_steps}, {self.weight_decay} and {self.keep_best}")
        if self.dataset == "cornell-crops" and self.use_depth:
            raise ValueError("--dataset cornell-crops holds RGB images only (no depth): add --no-use-depth --use-rgb")
        try:
            PipelineConfig.from_train(self)  # the data options: channels, crop, rotation, jitter, zoom, seed
        except ValueError as exc:
            raise ValueError(f"data flags: {exc}") from None
        if not 0.0 < self.split < 1.0:
            raise ValueError(f"--split must be in (0, 1), got {self.split}")
        if self.dataset != "synthetic" and not self.dataset_path:
            raise ValueError(f"--dataset {self.dataset} needs --dataset-path")
        from jaxgrasp.models.losses import LOSS_KINDS

        if self.loss not in LOSS_KINDS:
            raise ValueError(f"--loss must be one of {LOSS_KINDS}, got {self.loss!r}")
        if not 0.0 <= self.iou_threshold < 1.0:
            raise ValueError(f"--iou-threshold must be in [0, 1), got {self.iou_threshold}")
        if self.head_features < 1:
            raise ValueError(f"--head-features must be >= 1, got {self.head_features}")
        if not self.grasp_weight > 0:
            raise ValueError(f"--grasp-weight must be > 0, got {self.grasp_weight}")
        from jaxgrasp.training.recipes import RECIPES

        if self.recipe is not None and self.recipe not in RECIPES:
            raise ValueError(f"--recipe {self.recipe}: unknown; known: {', '.join(sorted(RECIPES))}")
        if self.split_kind not in (None, "image", "object"):
            raise ValueError(f"--split-kind must be image or object, got {self.split_kind!r}")
        if isinstance(self.freeze, str) or isinstance(self.reinit, str):
            raise ValueError("freeze and reinit are tuples of patterns, not one string")
        from jaxgrasp.transfer import expand_patterns  # checks presets and regular expressions

        for flag, patterns in (("--freeze", self.freeze), ("--reinit", self.reinit)):
            try:
                expand_patterns(patterns)
            except ValueError as exc:
                raise ValueError(f"{flag}: {exc}") from None
        if self.unfreeze_after is not None:
            if self.unfreeze_after < 0:
                raise ValueError(f"--unfreeze-after must be >= 0 epochs, got {self.unfreeze_after}")
            if not expand_patterns(self.freeze):
                raise ValueError("--unfreeze-after needs --freeze: nothing is frozen to unfreeze")
        return self


def _is_bool(tp) -> bool:
    return tp is bool or tp == "bool"


def add_flags(parser: argparse.ArgumentParser, cls=TrainConfig, defaults: dict | None = None,
              default_notes: dict | None = None) -> None:
    """One `--kebab-case` flag per field; booleans get `--x/--no-x` and also take a value, `--x 1` / `--x 0`
    (`BoolFlag`, as GG-CNN and GR-ConvNet spell them). `defaults` replaces field defaults; `default_notes`
    replaces the '(default: ...)' text of a field's help."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        default = (defaults or {}).get(f.name, f.default)
        note = (default_notes or {}).get(f.name) or f.metadata.get("default_note")
        shown = (" ".join(default) or "none") if isinstance(default, tuple) else default
        help_text = (f.metadata.get("help", "") + f" (default: {note or shown})").replace("%", "%%")
        tp = hints[f.name]
        if _is_bool(tp):
            parser.add_argument(flag, default=default, action=BoolFlag, help=help_text)
        elif f.metadata.get("nargs"):
            parser.add_argument(flag, default=default, nargs=f.metadata["nargs"], help=help_text)
        else:
            base = next((t for t in typing.get_args(tp) if t is not type(None)), tp)
            conv = base if base in (int, float, str) else str
            parser.add_argument(flag, default=default, type=_none_or(conv), help=help_text)


BOOL_WORDS = {"1": True, "true": True, "yes": True, "on": True, "0": False, "false": False, "no": False, "off": False}


def parse_bool(text: str) -> bool:
    """'1'/'0', 'true'/'false', 'yes'/'no', 'on'/'off' (any case) as a bool; ValueError otherwise."""
    try:
        return BOOL_WORDS[str(text).strip().lower()]
    except KeyError:
        raise ValueError(f"expected 1/0, true/false, yes/no or on/off, got {text!r}") from None


class BoolFlag(argparse.Action):
    """A boolean flag written any of the ways the field writes it: `--x` (on), `--no-x` (off), and
    `--x 1`, `--x 0`, `--x=true`, `--x no` (GG-CNN's and GR-ConvNet's `--use-depth 1 --use-rgb 0`).

    The value is optional (nargs='?'), so `--x` followed by another flag is simply on; a value that is not
    one of `BOOL_WORDS` is a usage error naming the flag. `--no-x` takes no value.
    """

    def __init__(self, option_strings, dest, default=None, required=False, help=None):
        strings = []
        for s in option_strings:
            strings.append(s)
            if s.startswith("--") and not s.startswith("--no-"):
                strings.append("--no-" + s[2:])
        super().__init__(strings, dest, nargs="?", default=default, required=required, help=help, metavar="0|1")

    def __call__(self, parser, namespace, values, option_string=None):
        if option_string is not None and option_string.startswith("--no-"):
            if values is not None:
                raise argparse.ArgumentError(self, f"{option_string} takes no value (got {values!r}); "
                                                   f"write {option_string} or --{option_string[5:]} 0")
            setattr(namespace, self.dest, False)
            return
        try:
            setattr(namespace, self.dest, True if values is None else parse_bool(values))
        except ValueError as exc:
            raise argparse.ArgumentError(self, str(exc)) from None

    def format_usage(self) -> str:
        return " | ".join(self.option_strings)


def _none_or(conv):
    def parse(text: str):
        return None if text.lower() == "none" else conv(text)
    parse.__name__ = conv.__name__
    return parse


def from_args(args: argparse.Namespace, cls=TrainConfig) -> TrainConfig:
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return cls(**values).validate()
