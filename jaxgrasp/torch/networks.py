"""PyTorch mirrors of the jaxgrasp networks, with the authors' module names so their state_dict loads strictly.

Structure (NCHW): ``stem`` = Sequential(conv 3x3, BN, ReLU, MaxPool 2x2), ``fire2``..``fire9`` each with
Sequentials ``squeeze``, ``expand_1x1``, ``expand_3x3`` = (conv, BN, ReLU), ``conv10``, the shared
``maxpool``, an ``upsample`` to the input size (``F.interpolate(mode='nearest')``, whose index rule
``jaxgrasp.models.upsample_nearest`` copies) and 1x1 heads ``pos_output``, ``cos_output``, ``sin_output``,
``width_output`` (or ``angle_output`` for the class head). CBAM (``cbam1``, ``cbam2``) and ASPP (``aspp``) sit
where the linen module has them; when a net has none they are ``nn.Identity`` (no state_dict keys), so one
``forward`` serves every variant and scripts (``torch.jit.script``) as well as it traces.

``forward`` returns a tuple of NCHW maps, GG-CNN style: (pos, cos, sin, width) for the regression head,
(pos, angle_logits, width) for the class head; ``net.output_names`` names them as jaxgrasp's dict keys
('quality', ...). Train-mode caveat: the ASPP image-pooling branch's BatchNorm2d sees one value per channel,
which torch refuses in training with batch 1 ("Expected more than 1 value per channel"); use batch >= 2.

``from_config(fields)`` builds a mirror from plain constructor fields (what ``mirror_fields`` returns and an
export's JSON sidecar stores) without importing JAX: this module needs only torch, numpy and
``jaxgrasp.architecture``, so a robot can load an export (``jaxgrasp.export_runtime``) where JAX is not installed.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from jaxgrasp.architecture import CONV10_FEATURES, FIRES, HEADS, default_aspp_channels, output_names
from jaxgrasp.grasp import NUM_ANGLE_CLASSES

# Nothing here imports JAX at module level: ``from_config`` builds a mirror from plain constructor fields (an
# export's JSON sidecar) on a machine without JAX; ``mirror`` and ``build_torch`` import the registry lazily.
MIRROR_FIELDS = ("in_channels", "head", "cbam", "cbam_reduction", "aspp", "aspp_rates", "aspp_placement",
                 "aspp_channels", "head_features", "members")


def conv_bn_relu(cin: int, cout: int, kernel: int, *, bias: bool = True, dilation: int = 1) -> nn.Sequential:
    """Sequential(conv, BN, ReLU): indices 0 and 1 are jaxgrasp's ``conv`` and ``bn``."""
    pad = dilation * (kernel // 2)
    return nn.Sequential(nn.Conv2d(cin, cout, kernel, padding=pad, dilation=dilation, bias=bias),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Fire(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, squeeze_channels: int):
        super().__init__()
        self.squeeze = conv_bn_relu(in_channels, squeeze_channels, 1)
        self.expand_1x1 = conv_bn_relu(squeeze_channels, out_channels // 2, 1)
        self.expand_3x3 = conv_bn_relu(squeeze_channels, out_channels // 2, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.squeeze(x)
        return torch.cat([self.expand_1x1(x), self.expand_3x3(x)], 1)


class ChannelAttention(nn.Module):
    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        hidden = max(channels // reduction, 1)
        self.fc1 = nn.Conv2d(channels, hidden, 1, bias=False)
        self.fc2 = nn.Conv2d(hidden, channels, 1, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        avg = F.adaptive_avg_pool2d(x, 1)
        mx = F.adaptive_max_pool2d(x, 1)
        return torch.sigmoid(self.fc2(F.relu(self.fc1(avg))) + self.fc2(F.relu(self.fc1(mx))))


class SpatialAttention(nn.Module):
    def __init__(self, kernel: int = 7):
        super().__init__()
        self.conv = nn.Conv2d(2, 1, kernel, padding=kernel // 2, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pooled = torch.cat([x.mean(dim=1, keepdim=True), x.amax(dim=1, keepdim=True)], 1)
        return torch.sigmoid(self.conv(pooled))


class CBAM(nn.Module):
    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        self.channel = ChannelAttention(channels, reduction)
        self.spatial = SpatialAttention()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.channel(x) * x
        return self.spatial(x) * x


class ASPP(nn.Module):
    """DeepLab v3 ASPP as ``jaxgrasp.models.ASPP`` (bias-free convs before BN, no dropout, linear projection)."""

    def __init__(self, in_channels: int, out_channels: int, channels: int, rates: Sequence[int]):
        super().__init__()
        self.branch_1x1 = conv_bn_relu(in_channels, channels, 1, bias=False)
        self.atrous = nn.ModuleList([conv_bn_relu(in_channels, channels, 3, bias=False, dilation=int(rate))
                                     for rate in rates])
        self.pooling = conv_bn_relu(in_channels, channels, 1, bias=False)
        self.project = conv_bn_relu(channels * (len(rates) + 2), out_channels, 1, bias=False)[:2]  # linear

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        outs = [self.branch_1x1(x)]
        for branch in self.atrous:
            outs.append(branch(x))
        pooled = self.pooling(F.adaptive_avg_pool2d(x, 1))
        outs.append(pooled.expand(-1, -1, x.shape[2], x.shape[3]))
        return self.project(torch.cat(outs, 1))


class Upsample(nn.Module):
    """Nearest upsample to a reference tensor's spatial size (torch's ``nn.Upsample(size=...)`` rule)."""

    def forward(self, x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return F.interpolate(x, size=[like.shape[2], like.shape[3]], mode="nearest")


class GraspSqueezeNetTorch(nn.Module):
    """The torch mirror of ``jaxgrasp.models.GraspSqueezeNet`` (same fields; see the module docstring)."""

    def __init__(self, in_channels: int = 1, head: str = "regression", cbam: bool = False, cbam_reduction: int = 16,
                 aspp: bool = False, aspp_rates: Sequence[int] = (6, 12, 18), aspp_placement: str = "conv10",
                 aspp_channels: int | None = None, head_features: int = CONV10_FEATURES):
        super().__init__()
        if head not in HEADS:
            raise ValueError(f"head must be one of {HEADS}, got {head!r}")
        wanted = GraspSqueezeNetTorchClass if head == "classification" else GraspSqueezeNetTorch
        if (head == "classification") != isinstance(self, GraspSqueezeNetTorchClass):
            raise ValueError(f"head {head!r} needs class {wanted.__name__}, not {type(self).__name__}; "
                             f"mirror() and build_torch() pick it")
        self.head = head
        self.output_names = output_names(head)
        self.stem = nn.Sequential(nn.Conv2d(in_channels, 48, 3, padding=1), nn.BatchNorm2d(48), nn.ReLU(inplace=True),
                                  nn.MaxPool2d(2, 2))
        self.cbam1 = CBAM(48, cbam_reduction) if cbam else nn.Identity()
        cin = 48
        for name, features, squeeze, _ in FIRES:
            setattr(self, name, Fire(cin, features, squeeze))
            cin = features
        self.cbam2 = CBAM(cin, cbam_reduction) if cbam else nn.Identity()
        f = int(head_features)
        channels = aspp_channels or default_aspp_channels(aspp_placement, f)
        if aspp and aspp_placement == "fire9":
            self.conv10 = nn.Identity()
            self.aspp = ASPP(cin, f, channels, aspp_rates)
        else:
            self.conv10 = nn.Conv2d(cin, f, 1)
            self.aspp = ASPP(f, f, channels, aspp_rates) if aspp else nn.Identity()
        self.maxpool = nn.MaxPool2d(2, 2)
        self.upsample = Upsample()
        self.pos_output = nn.Conv2d(f, 1, 1)
        if head == "classification":
            self.angle_output = nn.Conv2d(f, NUM_ANGLE_CLASSES, 1)
        else:
            self.cos_output = nn.Conv2d(f, 1, 1)
            self.sin_output = nn.Conv2d(f, 1, 1)
        self.width_output = nn.Conv2d(f, 1, 1)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """The head_features-channel map before the upsample (the authors' 4-channel ``c10``)."""
        h = self.stem[2](self.stem[1](self.stem[0](x)))
        h = self.stem[3](self.cbam1(h))
        f2 = self.fire2(h)
        f3 = self.fire3(f2) + f2
        f4 = self.maxpool(self.fire4(f3))
        f5 = self.fire5(f4) + f4
        f6 = self.fire6(f5)
        f7 = self.fire7(f6) + f6
        f8 = self.maxpool(self.fire8(f7))
        f9 = self.cbam2(self.fire9(f8))
        return self.aspp(self.conv10(f9))

    def forward(self, x: torch.Tensor):
        return self._heads(self.upsample(self.features(x), x))

    def _heads(self, h: torch.Tensor):
        return self.pos_output(h), self.cos_output(h), self.sin_output(h), self.width_output(h)


class GraspSqueezeNetTorchClass(GraspSqueezeNetTorch):
    """The class-head mirror: forward returns (pos, angle_logits (B,19,H,W), width)."""

    def _heads(self, h: torch.Tensor):
        return self.pos_output(h), self.angle_output(h), self.width_output(h)


class GraspEnsembleTorch(nn.Module):
    """The mirror of ``jaxgrasp.models.GraspEnsemble``: ``members`` mirrors (a ModuleList, whose index i is the
    linen ``members_i``), their maps combined by the ensemble's rule (means; the angle classes' mean softmax as
    log-probabilities)."""

    def __init__(self, members: int, **fields: Any):
        super().__init__()
        if isinstance(members, bool) or not isinstance(members, int) or members < 2:
            raise ValueError(f"an ensemble needs members >= 2, got {members!r}")
        self.members = nn.ModuleList(_single(fields) for _ in range(members))
        self.head = self.members[0].head
        self.output_names = self.members[0].output_names

    def forward(self, x: torch.Tensor):
        outputs = [member(x) for member in self.members]
        combined = []
        for name, maps in zip(self.output_names, zip(*outputs)):
            stacked = torch.stack(maps)
            if name == "angle_logits":
                combined.append(torch.logsumexp(F.log_softmax(stacked, dim=2), dim=0) - float(np.log(len(maps))))
            else:
                combined.append(stacked.mean(0))
        return tuple(combined)


def mirror_fields(network: Any) -> dict[str, Any]:
    """The mirror's constructor fields (JSON-able) for a linen module, network description or name: what
    ``from_config`` takes. Needs JAX (it resolves the description through ``jaxgrasp.models``)."""
    from jaxgrasp.models.ensemble import members_of
    from jaxgrasp.models.registry import build_network

    model = build_network(network)
    fields = dict(in_channels=int(model.in_channels), head=model.head, cbam=bool(model.cbam),
                  cbam_reduction=int(model.cbam_reduction), aspp=bool(model.aspp),
                  aspp_rates=[int(r) for r in model.aspp_rates], aspp_placement=model.aspp_placement,
                  aspp_channels=None if model.aspp_channels is None else int(model.aspp_channels),
                  head_features=int(model.head_features))
    return fields if members_of(model) == 1 else {**fields, "members": members_of(model)}


def from_config(config: Mapping[str, Any]) -> GraspSqueezeNetTorch | GraspEnsembleTorch:
    """A fresh mirror from constructor fields (``mirror_fields``' dict) or from an export's JSON sidecar
    (which holds them under ``'mirror'``). Pure torch: no JAX is imported."""
    fields = dict(config.get("mirror", config))
    unknown = sorted(set(fields) - set(MIRROR_FIELDS))
    if unknown:
        raise ValueError(f"mirror config has unknown field(s) {unknown}; expected some of {list(MIRROR_FIELDS)}")
    members = fields.pop("members", 1)
    return _single(fields) if members == 1 else GraspEnsembleTorch(members, **fields)


def _single(fields: Mapping[str, Any]) -> GraspSqueezeNetTorch:
    fields = dict(fields)
    if "aspp_rates" in fields:
        fields["aspp_rates"] = tuple(fields["aspp_rates"])
    cls = GraspSqueezeNetTorchClass if fields.get("head") == "classification" else GraspSqueezeNetTorch
    return cls(**fields)


def mirror(network: Any) -> GraspSqueezeNetTorch:
    """The torch mirror of a linen module, a network description ``{'name', 'options'}`` or a name (fresh weights)."""
    return from_config(mirror_fields(network))


def build_torch(name: str, in_channels: int = 1, **options: Any) -> GraspSqueezeNetTorch:
    """Torch twin of ``jaxgrasp.models.build``: same names, same options, same validation."""
    from jaxgrasp.models.registry import build

    return mirror(build(name, in_channels, **options))


def run_torch(net: nn.Module, x: np.ndarray) -> dict[str, np.ndarray]:
    """Eval-mode forward of NHWC numpy ``x``; returns jaxgrasp's dict of NHWC numpy maps."""
    net.eval()
    with torch.no_grad():
        outs = net(torch.from_numpy(np.ascontiguousarray(np.asarray(x, np.float32).transpose(0, 3, 1, 2))))
    return {k: v.numpy().transpose(0, 2, 3, 1) for k, v in zip(net.output_names, outs)}
