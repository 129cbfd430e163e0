"""Several trained networks of one architecture run as one: their maps averaged, as one set of outputs.

An ensemble is a network like any other (same outputs, same decoder, same exports): ``build(name,
members=N)`` returns a ``GraspEnsemble``, whose variables hold one member's tree under each of ``members_0``
.. ``members_{N-1}``, and whose description carries ``'members': N`` among its options. Everything that takes a
network (evaluation, `GraspDetector`, the exports and their torch mirror) therefore runs an ensemble without
knowing it is one. `stack_members` builds its variables from trained checkpoints (``train.ensemble``).

The maps combine as probabilities: quality, width, cos and sin by their mean, and the angle classes by the mean
of the members' softmax, returned as its log (``angle_logits`` whose softmax is that mean), so the class head's
grasp probability is the members' mean grasp probability. The torch mirror (``GraspEnsembleTorch``) applies
the same rule.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from jaxgrasp.models.squeezenet import GraspSqueezeNet

MEMBER = "members_{}"  # linen's name for list member i, which the torch mirror's ModuleList index maps to


def average_maps(outputs: Sequence[Mapping[str, jax.Array]]) -> dict[str, jax.Array]:
    """The ensemble's maps from its members': means, and the angle classes' mean probability as log-probabilities."""
    out = {}
    for key in outputs[0]:
        stacked = jnp.stack([o[key] for o in outputs])
        if key == "angle_logits":
            out[key] = jax.nn.logsumexp(jax.nn.log_softmax(stacked, axis=-1), axis=0) - math.log(len(outputs))
        else:
            out[key] = jnp.mean(stacked, axis=0)
    return out


class GraspEnsemble(GraspSqueezeNet):
    """``members`` copies of the ``GraspSqueezeNet`` its other fields describe, each with its own variables."""

    members: int = 2

    @nn.compact
    def __call__(self, x: jax.Array, train: bool = False) -> dict[str, jax.Array]:
        if isinstance(self.members, bool) or not isinstance(self.members, int) or self.members < 2:
            raise ValueError(f"an ensemble needs members >= 2, got {self.members!r}")
        fields = member_fields(self)
        return average_maps([GraspSqueezeNet(**fields, name=MEMBER.format(i))(x, train) for i in range(self.members)])


def member_fields(model: GraspSqueezeNet) -> dict[str, Any]:
    """The fields of one member (the model's own for a single network)."""
    names = [f.name for f in dataclasses.fields(GraspSqueezeNet) if f.init and f.name not in ("parent", "name")]
    return {k: getattr(model, k) for k in names}


def members_of(model: GraspSqueezeNet) -> int:
    """How many networks ``model`` runs: its ``members``, or 1."""
    return model.members if isinstance(model, GraspEnsemble) else 1


def stack_members(member_variables: Sequence[Mapping[str, Any]]) -> dict:
    """An ensemble's ``{'params', 'batch_stats'}`` from its members' (each a single network's, same tree)."""
    if len(member_variables) < 2:
        raise ValueError(f"an ensemble needs at least 2 members, got {len(member_variables)}")
    shapes = [jax.tree_util.tree_map(jnp.shape, {c: v[c] for c in ("params", "batch_stats")})
              for v in member_variables]
    for i, s in enumerate(shapes[1:], 1):
        if s != shapes[0]:
            raise ValueError(f"member {i}'s variables differ in structure or shape from member 0's: the members "
                             f"must be one network with one configuration")
    return {c: {MEMBER.format(i): v[c] for i, v in enumerate(member_variables)} for c in ("params", "batch_stats")}


def unstack_members(variables: Mapping[str, Any], members: int) -> list[dict]:
    """The members' own ``{'params', 'batch_stats'}`` from an ensemble's (the inverse of `stack_members`);
    ``members`` 1 is a single network, returned as it is."""
    if members == 1:
        return [dict(variables)]
    return [{c: variables[c][MEMBER.format(i)] for c in ("params", "batch_stats")} for i in range(members)]


__all__ = ["GraspEnsemble", "MEMBER", "average_maps", "member_fields", "members_of", "stack_members",
           "unstack_members"]
