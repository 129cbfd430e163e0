"""Building blocks of the grasp networks: conv-BN-ReLU, Fire, CBAM, ASPP and torch's nearest upsample.

Every block is NHWC and names its children so that the parameter tree reads like the authors' torch
state_dict: a conv-BN(-ReLU) unit holds ``conv`` and ``bn`` (torch ``Sequential`` index 0 and 1), a Fire holds
``squeeze``, ``expand_1x1`` and ``expand_3x3``. BatchNorm follows torch's defaults (eps 1e-5, running averages
updated with weight 0.1 on the new batch, i.e. flax ``momentum=0.9``). The blocks own no I/O and no torch.

Frozen BatchNorm: the blocks that hold a BatchNorm take ``frozen_bn``, a tuple of regular expressions over
module paths ('fire2/squeeze/bn', from the root of ``apply``). A BN whose path is matched by one of them
(``re.fullmatch`` of the pattern followed by an optional '/...' suffix, so 'fire2' covers everything in
fire2) normalises with its running statistics and leaves them untouched even when ``train`` is True, so a
frozen layer is bit-for-bit unchanged by training (`jaxgrasp.transfer` computes the tuple from freeze
patterns).
"""

from __future__ import annotations

import functools
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.paths import path_matched

BN_MOMENTUM = 0.9  # flax keeps 0.9 of the old running average: torch's momentum 0.1
BN_EPSILON = 1e-5


def batch_norm(train: bool, name: str = "bn") -> nn.BatchNorm:
    """A BatchNorm with torch's BatchNorm2d defaults; batch statistics when ``train``."""
    return nn.BatchNorm(use_running_average=not train, momentum=BN_MOMENTUM, epsilon=BN_EPSILON, name=name)


def bn_is_frozen(module: nn.Module, frozen_bn: tuple[str, ...], name: str = "bn") -> bool:
    """Whether the BatchNorm child ``name`` of ``module`` (bound) is frozen by ``frozen_bn``."""
    return bool(frozen_bn) and path_matched("/".join((*module.path, name)), tuple(frozen_bn))


def conv(features: int, kernel: int, *, use_bias: bool = True, dilation: int = 1, name: str | None = None) -> nn.Conv:
    """A stride-1 conv with torch-style symmetric padding ``dilation * (kernel // 2)`` (size preserving)."""
    pad = dilation * (kernel // 2)
    return nn.Conv(features, (kernel, kernel), padding=((pad, pad), (pad, pad)), kernel_dilation=(dilation, dilation),
                   use_bias=use_bias, name=name)


class ConvBN(nn.Module):
    """conv -> BatchNorm -> ReLU; children ``conv`` and ``bn`` mirror torch ``Sequential(conv, bn, relu)``.

    ``fold_bn``: no BatchNorm, the conv always has a bias: the inference form whose variables
    ``jaxgrasp.models.fold.fold_batchnorm`` computes (one pass less over every activation)."""

    features: int
    kernel: int = 1
    use_bias: bool = True
    dilation: int = 1
    relu: bool = True
    frozen_bn: tuple[str, ...] = ()  # module-path patterns of frozen BatchNorms (module docstring)
    fold_bn: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        if self.fold_bn and train:
            raise ValueError("a network with folded BatchNorms is for inference only (train=False)")
        x = conv(self.features, self.kernel, use_bias=self.use_bias or self.fold_bn, dilation=self.dilation,
                 name="conv")(x)
        if not self.fold_bn:
            x = batch_norm(train and not bn_is_frozen(self, self.frozen_bn))(x)
        return nn.relu(x) if self.relu else x


class Fire(nn.Module):
    """SqueezeNet Fire module of the authors' net: squeeze 1x1 to ``squeeze``, then 1x1 and 3x3 expands of
    ``features // 2`` channels each, concatenated 1x1 first. Every conv has a bias and a BN."""

    features: int
    squeeze: int
    frozen_bn: tuple[str, ...] = ()
    fold_bn: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        if self.features % 2:
            raise ValueError(f"Fire features must be even (two expands of half each), got {self.features}")
        unit = functools.partial(ConvBN, frozen_bn=self.frozen_bn, fold_bn=self.fold_bn)
        s = unit(self.squeeze, 1, name="squeeze")(x, train)
        e1 = unit(self.features // 2, 1, name="expand_1x1")(s, train)
        e3 = unit(self.features // 2, 3, name="expand_3x3")(s, train)
        return jnp.concatenate([e1, e3], axis=-1)


def max_pool_2x2(x: jax.Array) -> jax.Array:
    """torch ``MaxPool2d(2, 2)``: floor mode, an odd last row/column is dropped.

    A max over a reshape, not ``nn.max_pool``: XLA's CPU backend differentiates a reduce_window max through
    four index arrays per pooling, a fifth of the recipe's train step (``benchmarks/README.md``). The
    maps are the same; the gradient differs only where a window holds tied maxima, which it shares among
    them (torch gives it to the first). Every pooling here follows a ReLU, whose gradient is zero at the
    only values that tie in practice (zeros), so the parameters' gradients are the same."""
    n, h, w, c = x.shape
    x = x[:, : h - h % 2, : w - w % 2]
    return x.reshape(n, h // 2, 2, w // 2, 2, c).max(axis=(2, 4))


class ChannelAttention(nn.Module):
    """CBAM channel attention: a shared bias-free MLP (1x1 convs C -> max(C // r, 1) -> C, ReLU between) on the
    global average- and max-pooled features, summed, sigmoid. ``fc1``/``fc2`` are called once per pooling, so
    torchsummary (and ``param_table`` per call) counts them twice."""

    reduction: int = 16

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        channels = x.shape[-1]
        hidden = max(channels // self.reduction, 1)
        fc1 = nn.Conv(hidden, (1, 1), use_bias=False, name="fc1")
        fc2 = nn.Conv(channels, (1, 1), use_bias=False, name="fc2")
        avg = jnp.mean(x, axis=(1, 2), keepdims=True)
        mx = jnp.max(x, axis=(1, 2), keepdims=True)
        return nn.sigmoid(fc2(nn.relu(fc1(avg))) + fc2(nn.relu(fc1(mx))))


def _shifted_sum(planes: list[jax.Array], weights: jax.Array) -> jax.Array:
    """sum over taps (dy, dx) and planes c of weights[dy, dx, c] * plane_c shifted by (dy - r, dx - r), zero
    padded: a 'same' k x k correlation of (B, H, W) planes to one plane."""
    k = weights.shape[0]
    r = k // 2
    h, w = planes[0].shape[1:3]
    padded = [jnp.pad(p, ((0, 0), (r, r), (r, r))) for p in planes]
    out = None
    for dy in range(k):
        for dx in range(k):
            for c, p in enumerate(padded):
                term = p[:, dy:dy + h, dx:dx + w] * weights[dy, dx, c]
                out = term if out is None else out + term
    return out


def _xla_conv(x: jax.Array, kernel: jax.Array) -> jax.Array:
    r = kernel.shape[0] // 2
    return jax.lax.conv_general_dilated(x, kernel, (1, 1), ((r, r), (r, r)),
                                        dimension_numbers=("NHWC", "HWIO", "NHWC"))


@jax.custom_vjp
def few_channel_conv(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """The bias-free 'same' convolution of NHWC `x` (a few channels) with an HWIO `kernel` of one output, as a
    sum of shifted planes. XLA's CPU convolution is slow for so few channels: CBAM's 7x7 2 -> 1 spatial conv
    at 128 px, batch 8, took 18 ms forward, 1 ms as shifted planes (benchmarks/README.md). The input gradient
    is the same kind of sum (flipped kernel); the kernel's gradient, a reduction over the whole batch, stays
    XLA's."""
    return _shifted_sum([x[..., c] for c in range(x.shape[-1])], kernel[..., 0])[..., None]


def _few_channel_conv_fwd(x, kernel):
    return few_channel_conv(x, kernel), (x, kernel)


def _few_channel_conv_bwd(saved, grad):
    x, kernel = saved
    flipped = kernel[::-1, ::-1, :, 0]
    grad_x = jnp.stack([_shifted_sum([grad[..., 0]], flipped[..., c:c + 1]) for c in range(x.shape[-1])], axis=-1)
    grad_kernel = jax.vjp(lambda k: _xla_conv(x, k), kernel)[1](grad)[0]
    return grad_x, grad_kernel


few_channel_conv.defvjp(_few_channel_conv_fwd, _few_channel_conv_bwd)


class SpatialAttention(nn.Module):
    """CBAM spatial attention: [channel mean, channel max] -> bias-free 7x7 conv (padding 3) -> sigmoid.

    The conv's kernel is ``conv/kernel`` (7, 7, 2, 1), initialised as flax's ``nn.Conv`` does, run by
    `few_channel_conv`."""

    kernel: int = 7

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        pooled = jnp.concatenate([jnp.mean(x, axis=-1, keepdims=True), jnp.max(x, axis=-1, keepdims=True)], axis=-1)
        return nn.sigmoid(_SpatialConv(self.kernel, name="conv")(pooled))


class _SpatialConv(nn.Module):
    kernel: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (self.kernel, self.kernel, x.shape[-1], 1))
        return few_channel_conv(x, kernel.astype(x.dtype))


class CBAM(nn.Module):
    """Convolutional Block Attention Module (Woo et al. 2018): y = s(c(x) * x) * (c(x) * x)."""

    reduction: int = 16

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        x = ChannelAttention(self.reduction, name="channel")(x) * x
        return SpatialAttention(name="spatial")(x) * x


class ASPP(nn.Module):
    """Atrous Spatial Pyramid Pooling, DeepLab v3 layout (as torchvision's ``ASPP``, without its dropout).

    Branches ``branch_1x1``, ``atrous_0``..``atrous_{N-1}`` (3x3, dilation = each rate; torch's ModuleList
    ``atrous.0``..) and ``pooling`` (global
    average -> 1x1 conv, broadcast back), each conv + BN + ReLU with ``channels`` outputs; concatenated in
    that order and projected by ``project`` (1x1 conv + BN, no ReLU) to ``features``. Convs have no bias since
    a BN follows (as in DeepLab v3 / torchvision). DeepLab's projection ends in a ReLU because more layers
    follow it; here only the 1x1 output heads do, from as few as 4 channels, and a ReLU there leaves the heads
    non-negative features that die easily (the angle maps then never learn), so the projection is linear,
    like conv10 that it replaces or follows. The pooling branch's BN sees one value per channel and
    image: flax accepts batch 1 in training (the branch then outputs its BN bias), torch's BatchNorm2d raises.
    """

    features: int
    channels: int
    rates: Sequence[int] = (6, 12, 18)
    frozen_bn: tuple[str, ...] = ()
    fold_bn: bool = False

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> jax.Array:
        unit = functools.partial(ConvBN, use_bias=False, frozen_bn=self.frozen_bn, fold_bn=self.fold_bn)
        outs = [unit(self.channels, 1, name="branch_1x1")(x, train)]
        for i, rate in enumerate(self.rates):
            outs.append(unit(self.channels, 3, dilation=int(rate), name=f"atrous_{i}")(x, train))
        pooled = unit(self.channels, 1, name="pooling")(jnp.mean(x, axis=(1, 2), keepdims=True), train)
        outs.append(jnp.broadcast_to(pooled, x.shape[:3] + (self.channels,)))
        return unit(self.features, 1, relu=False, name="project")(jnp.concatenate(outs, axis=-1), train)


def nearest_indices(in_size: int, out_size: int) -> np.ndarray:
    """Source indices of torch's ``nn.Upsample(size=out, mode='nearest')`` along one axis.

    torch computes ``min(floor(float32(dst) * float32(in / out)), in - 1)`` in single precision, which is not
    the exact ``dst * in // out`` (2 -> 82 differs at dst 41) and not ``jax.image.resize``'s half-pixel rule.
    """
    scale = np.float32(in_size) / np.float32(out_size)
    src = np.floor(np.arange(out_size, dtype=np.float32) * scale).astype(np.int64)
    return np.minimum(src, in_size - 1).astype(np.int32)


def _upsample_axis(x: jax.Array, axis: int, out_size: int) -> jax.Array:
    """One axis of `upsample_nearest`. Where torch's indices are each source row repeated k times (an integer
    factor, e.g. 16 -> 128) it is `jnp.repeat`, a broadcast whose gradient is a sum; XLA's CPU backend runs
    the gather's gradient (a scatter-add) several times slower. Otherwise a static gather."""
    in_size = x.shape[axis]
    src = nearest_indices(in_size, out_size)
    k = out_size // in_size
    if out_size % in_size == 0 and np.array_equal(src, np.repeat(np.arange(in_size), k)):
        return jnp.repeat(x, k, axis=axis, total_repeat_length=out_size)
    return jnp.take(x, src, axis=axis)


def upsample_nearest(x: jax.Array, size: tuple[int, int]) -> jax.Array:
    """Nearest upsample of NHWC ``x`` to ``size`` = (H, W) with torch's index rule (`nearest_indices`)."""
    return _upsample_axis(_upsample_axis(x, 1, size[0]), 2, size[1])
