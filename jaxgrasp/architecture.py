"""The SqueezeNet grasp network's layer table, shared by the linen module and the torch mirror.

Plain Python (no JAX, no torch), so that ``jaxgrasp.torch.networks`` can build a mirror on a machine without
JAX, e.g. a robot loading an export. ``jaxgrasp.models.squeezenet`` re-exports every name here.
"""

from __future__ import annotations

HEADS = ("regression", "classification")
ASPP_PLACEMENTS = ("conv10", "fire9")
CONV10_FEATURES = 4  # the authors' conv10 width: the default `head_features`

# (name, features, squeeze, residual from the previous fire) in the authors' order.
FIRES = (
    ("fire2", 64, 8, False), ("fire3", 64, 8, True), ("fire4", 128, 32, False),
    ("fire5", 128, 32, True), ("fire6", 192, 24, False), ("fire7", 192, 24, True), ("fire8", 256, 32, False),
    ("fire9", 256, 32, False),
)
POOL_AFTER = ("fire4", "fire8")


def output_names(head: str) -> tuple[str, ...]:
    """Keys of the dict the network returns, in the order of the torch mirror's output tuple."""
    return ("quality", "cos", "sin", "width") if head == "regression" else ("quality", "angle_logits", "width")


def default_aspp_channels(placement: str, head_features: int = CONV10_FEATURES) -> int:
    """Branch width when none is given: conv10's width on conv10's output, and 8 on fire9's 256 channels, where
    each output channel of the three dilated 3x3 branches costs 9 * 256 weights (the parameter counts of both
    placements: docs/design-notes.md)."""
    return int(head_features) if placement == "conv10" else 8
