"""What the batches contain: `PipelineConfig`, its vocabularies, and the network's input channel count.

Plain Python (no numpy, grain or JAX), so that the training flags (`jaxgrasp.training.config`), the pipeline
(`jaxgrasp.data.pipeline`), the per-sample transforms (`jaxgrasp.data.transforms`) and the robot side
(`jaxgrasp.frames`) all read the data options from here without importing one another.
"""

from __future__ import annotations

import dataclasses
from typing import Any

CROP_POLICIES = ("centre", "label-centre")
ROTATE_MODES = ("none", "random", "90")
CHANNELS = ("depth", "rgb")  # the network input's images, in channel order
CHANNEL_WIDTHS = {"depth": 1, "rgb": 3}


def input_channels(use_depth: bool, use_rgb: bool) -> int:
    """Channels of the network input: depth first (one), then RGB (three)."""
    return CHANNEL_WIDTHS["depth"] * bool(use_depth) + CHANNEL_WIDTHS["rgb"] * bool(use_rgb)


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """Everything that decides what the batches contain. `make_loader(..., train=False)` turns off the
    augmentation, the shuffle and the repetition of the same config (one code path for both)."""

    input_size: int = 300  # side of the network input, pixels
    crop_size: int | None = None  # side of the square cut from the frame, resized to input_size (None: same)
    use_depth: bool = True  # depth channel (first)
    use_rgb: bool = False  # three RGB channels (after depth)
    crop: str = "centre"  # 'centre' or 'label-centre' (GG-CNN's; places the crop using the labels)
    rotate: str = "90"  # training rotation: 'none', 'random' (uniform +-max_rotation_deg) or '90' (GG-CNN)
    max_rotation_deg: float = 180.0
    zoom_range: tuple[float, float] = (0.5, 1.0)  # GG-CNN zoom: keep zoom * crop_size, resize up
    flip: bool = False  # random horizontal and vertical flips (each with probability 1/2)
    contrast: float = 0.0  # RGB contrast factor uniform in [1 - contrast, 1 + contrast]
    noise_std: float = 0.0  # Gaussian noise added to the normalised input
    saturation: float = 0.0  # RGB saturation factor uniform in [1 - saturation, 1 + saturation]
    colour: float = 0.0  # per-channel RGB gain uniform in [1 - colour, 1 + colour] (white balance)
    max_rectangles: int = 100  # K: ground-truth rectangles kept per image (padded to K)
    seed: int = 0
    batch_size: int = 8
    num_workers: int = 0  # grain worker processes; 0 loads in the main process
    shuffle: bool = True
    num_epochs: int | None = None  # None: repeat forever
    drop_remainder: bool = True  # drop a last partial batch (training default)
    pad_remainder: bool = False  # instead fill it with rows of zeros marked valid=False (fixed shapes)
    max_bad_fraction: float = 0.1  # stop when more than this fraction of the split fails to load
    read_threads: int = 1  # threads per process reading batches ahead (0: none)
    prefetch_batches: int = 2  # batches buffered per process
    shard_index: int = 0  # this process's share of every global batch (a run of several processes) ...
    shard_count: int = 1  # ... of shard_count: rows [index * B/count, (index + 1) * B/count) of each batch

    def __post_init__(self):
        if self.input_size < 1 or (self.crop_size is not None and self.crop_size < 1):
            raise ValueError(f"input_size/crop_size must be positive, got {self.input_size}/{self.crop_size}")
        if not (self.use_depth or self.use_rgb):
            raise ValueError("use_depth and use_rgb are both False: the network would get no input channel")
        if self.crop not in CROP_POLICIES:
            raise ValueError(f"crop={self.crop!r}: expected one of {CROP_POLICIES}")
        if self.rotate not in ROTATE_MODES:
            raise ValueError(f"rotate={self.rotate!r}: expected one of {ROTATE_MODES}")
        for name in ("contrast", "saturation", "colour"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name}={getattr(self, name)}: expected a jitter amplitude in [0, 1)")
        lo, hi = self.zoom_range
        if not 0 < lo <= hi:
            raise ValueError(f"zoom_range={self.zoom_range}: expected 0 < low <= high")
        if self.batch_size < 1 or self.max_rectangles < 1 or self.num_workers < 0:
            raise ValueError("batch_size and max_rectangles must be >= 1 and num_workers >= 0, got "
                             f"{self.batch_size}, {self.max_rectangles}, {self.num_workers}")
        if self.num_epochs is not None and self.num_epochs < 1:
            raise ValueError(f"num_epochs must be >= 1 or None (forever), got {self.num_epochs}")
        if not 0 <= self.max_bad_fraction <= 1:
            raise ValueError(f"max_bad_fraction must be in [0, 1], got {self.max_bad_fraction}")
        if self.shard_count < 1 or not 0 <= self.shard_index < self.shard_count or self.batch_size % self.shard_count:
            raise ValueError(f"shard {self.shard_index} of {self.shard_count}: need 0 <= index < count and a batch "
                             f"size ({self.batch_size}) that the count divides")
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"seed must be in [0, 2**32), got {self.seed}")

    @classmethod
    def from_train(cls, config: Any, **overrides) -> PipelineConfig:
        """The pipeline of a training run: every field the run's configuration (a `TrainConfig`, or any object
        with its attributes) has under the same name, its `zoom` as the zoom range (zoom, 1), and padded last
        evaluation batches (fixed shapes for the compiled eval step); `overrides` (e.g. batch_size) last.

        Matching by name is the one translation: a data option added to both classes flows through without
        another line here."""
        names = {f.name for f in dataclasses.fields(cls)}
        values = {name: getattr(config, name) for name in names if hasattr(config, name)}
        values.update(zoom_range=(min(config.zoom, 1.0), 1.0), pad_remainder=True)
        values.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**values)

    @property
    def in_channels(self) -> int:
        return input_channels(self.use_depth, self.use_rgb)

    def for_evaluation(self) -> PipelineConfig:
        """Same input (size, crop, channels), no augmentation, one ordered pass keeping the last batch."""
        return dataclasses.replace(self, rotate="none", zoom_range=(1.0, 1.0), flip=False, contrast=0.0,
                                   noise_std=0.0, saturation=0.0, colour=0.0, shuffle=False, num_epochs=1,
                                   drop_remainder=False)
