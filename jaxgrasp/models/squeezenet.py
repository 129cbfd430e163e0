"""The paper's grasp networks: the authors' SqueezeNet, optionally with CBAM and ASPP, and its output heads.

One linen module, ``GraspSqueezeNet``, whose dataclass fields are the whole configuration (the registry in
``jaxgrasp.models.registry`` names the three presets). Layer for layer it is the authors' released torch net
(``stem``, ``fire2``..``fire9``, ``conv10``, heads), so their state_dict converts one key to one leaf:

    stem: conv3x3(in->48)+BN+ReLU [cbam1] maxpool2
    fire2(48->64)  fire3(64)+fire2  fire4(->128)  maxpool2
    fire5(128)+fire4  fire6(->192)  fire7(192)+fire6  fire8(->256)  maxpool2
    fire9(256) [cbam2]  conv10 1x1 256->F (no activation) [aspp F->F]
    nearest upsample to the input size (torch's index rule)  ->  1x1 heads F->1

F is ``head_features``: the authors' 4 by default. Four channels carry quality, width and the angle; the
angle-as-class head reads 19 logits from them and, trained from scratch, collapses onto a few classes, so
the training recipe (``TrainConfig.head_features``) widens conv10 (jaxgrasp.training.config).

The authors' state_dict holds nothing beyond these. Its module metadata also lists parameter-free modules:
``stem.2`` (ReLU), ``stem.3`` (max-pool), ``avg``, ``maxpool`` (shared by both pools) and ``upsample``. ``avg``
(an adaptive average pool in the classification SqueezeNet this code descends from) cannot be in the grasp
forward: it would make every map constant, while their weights give a sharp quality peak on the object.
No module follows ``conv10``: the released weights were trained without an activation there (with a ReLU
their width map goes negative on the background; the measurement is in docs/design-notes.md), so neither
this module nor the torch mirror applies one.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax

# The layer table lives in jaxgrasp.architecture (no JAX), so the torch mirror can be built without JAX.
from jaxgrasp.architecture import (  # noqa: F401
    ASPP_PLACEMENTS,
    CONV10_FEATURES,
    FIRES,
    HEADS,
    POOL_AFTER,
    default_aspp_channels,
    output_names,
)
from jaxgrasp.grasp import NUM_ANGLE_CLASSES  # the paper's 18 ten-degree bins + background (19)
from jaxgrasp.models.layers import ASPP, CBAM, ConvBN, Fire, max_pool_2x2, upsample_nearest
from jaxgrasp.paths import path_matched


class GraspSqueezeNet(nn.Module):
    """GG-CNN-style pixel-wise grasp network on the authors' SqueezeNet backbone (NHWC in, dict of maps out).

    ``head='regression'`` returns (B,H,W,1) maps quality, cos, sin, width; ``head='classification'`` returns
    quality, width and (B,H,W,19) ``angle_logits`` (class 0 background, 1..18 angle bins) from a 1x1 conv
    ``angle_output`` in place of ``cos_output``/``sin_output``. ``aspp_placement='conv10'`` puts the ASPP on
    conv10's output (F -> F, F = ``head_features``); ``'fire9'`` puts it on fire9's 256 channels projecting
    to F, replacing conv10.

    ``frozen_bn`` (module-path patterns, see ``jaxgrasp.models.layers``) makes the matching BatchNorm layers
    run on their running statistics and leave them unchanged even with ``train=True``. It is a training
    setting, not part of the architecture: ``describe`` leaves it out, parameters and the torch mirror do
    not depend on it, and ``model.clone(frozen_bn=...)`` sets it on a built network.

    ``fold_bn`` is the inference form without BatchNorms (``jaxgrasp.models.fold``): also left out of
    ``describe``, since checkpoints always hold the unfolded variables.
    """

    in_channels: int = 1
    head: str = "regression"
    cbam: bool = False
    cbam_reduction: int = 16
    aspp: bool = False
    aspp_rates: Sequence[int] = (6, 12, 18)
    aspp_placement: str = "conv10"
    aspp_channels: int | None = None
    head_features: int = CONV10_FEATURES
    frozen_bn: tuple[str, ...] = ()
    fold_bn: bool = False

    def _check(self, x: jax.Array) -> None:
        if self.head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {self.head!r}")
        if self.aspp_placement not in ASPP_PLACEMENTS:
            raise ValueError(f"aspp_placement must be one of {ASPP_PLACEMENTS}, got {self.aspp_placement!r}")
        if x.ndim != 4 or x.shape[-1] != self.in_channels:
            raise ValueError(f"input must be NHWC with {self.in_channels} channel(s) (in_channels), got shape "
                             f"{tuple(x.shape)}")
        if min(x.shape[1:3]) < 8:
            raise ValueError(f"input must be at least 8x8 (three 2x2 poolings), got {tuple(x.shape[1:3])}")
        if isinstance(self.frozen_bn, str) or not all(isinstance(p, str) for p in self.frozen_bn):
            raise ValueError(f"frozen_bn must be a tuple of module-path patterns, got {self.frozen_bn!r}")
        try:
            path_matched("", tuple(self.frozen_bn))  # a bad regular expression fails here, naming itself
        except ValueError as exc:
            raise ValueError(f"frozen_bn: {exc}") from None

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> dict[str, jax.Array]:
        self._check(x)
        fz, fold = tuple(self.frozen_bn), self.fold_bn
        h = ConvBN(48, 3, frozen_bn=fz, fold_bn=fold, name="stem")(x, train)
        if self.cbam:
            h = CBAM(self.cbam_reduction, name="cbam1")(h)
        h = max_pool_2x2(h)
        for name, features, squeeze, residual in FIRES:
            out = Fire(features, squeeze, frozen_bn=fz, fold_bn=fold, name=name)(h, train)
            h = out + h if residual else out
            if name in POOL_AFTER:
                h = max_pool_2x2(h)
        if self.cbam:
            h = CBAM(self.cbam_reduction, name="cbam2")(h)
        features = self.head_features
        channels = self.aspp_channels or default_aspp_channels(self.aspp_placement, features)
        aspp = ASPP(features, channels, tuple(self.aspp_rates), frozen_bn=fz, fold_bn=fold, name="aspp")
        if self.aspp and self.aspp_placement == "fire9":
            h = aspp(h, train)
        else:
            h = nn.Conv(features, (1, 1), name="conv10")(h)
            if self.aspp:
                h = aspp(h, train)
        # The 1x1 heads run before the upsample: a pointwise map commutes with nearest upsampling, so the
        # maps are the authors' (heads after the upsample) at 1/64 of the head cost.
        quality = nn.Conv(1, (1, 1), name="pos_output")(h)
        if self.head == "classification":
            logits = nn.Conv(NUM_ANGLE_CLASSES, (1, 1), name="angle_output")(h)
            width = nn.Conv(1, (1, 1), name="width_output")(h)
            maps = {"quality": quality, "angle_logits": logits, "width": width}
        else:
            cos = nn.Conv(1, (1, 1), name="cos_output")(h)
            sin = nn.Conv(1, (1, 1), name="sin_output")(h)
            width = nn.Conv(1, (1, 1), name="width_output")(h)
            maps = {"quality": quality, "cos": cos, "sin": sin, "width": width}
        return {k: upsample_nearest(v, x.shape[1:3]) for k, v in maps.items()}
