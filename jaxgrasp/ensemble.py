"""Trained checkpoints of one network joined into one ensemble checkpoint (`jaxgrasp.models.ensemble`).

The result is an ordinary checkpoint (network description with ``members``, variables, the first member's
training config and input spec), so evaluation, prediction, the exports and `GraspDetector` take it as they
take any other. Members that are ensembles themselves contribute their own members.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Sequence

from jaxgrasp.atomic import write_directory_atomically


@dataclasses.dataclass(frozen=True)
class JoinReport:
    out: pathlib.Path
    network: dict  # the ensemble's description
    members: tuple[tuple[str, int], ...]  # (checkpoint, step) of each source


def _single(network: dict) -> dict:
    options = {k: v for k, v in network.get("options", {}).items() if k != "members"}
    return {"name": network["name"], "options": options}


def join_checkpoints(checkpoints: Sequence[str | os.PathLike], out: str | os.PathLike, *, step: str | int = "best",
                     overwrite: bool = False) -> JoinReport:
    """Write the ensemble of ``checkpoints`` (each read at ``step``) to ``out``, atomically (a directory
    renamed into place). They must hold one network with one configuration and one input spec."""
    from jaxgrasp import models
    from jaxgrasp.checkpoint import read_checkpoint, save_variables
    from jaxgrasp.models.ensemble import unstack_members

    if len(checkpoints) < 2:
        raise ValueError(f"an ensemble joins at least 2 checkpoints, got {len(checkpoints)}")
    out = pathlib.Path(out).expanduser().absolute()
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: already exists; pass --overwrite to replace it")
    first, members, sources = None, [], []
    for path in checkpoints:
        ckpt = read_checkpoint(path, step)
        single = _single(ckpt.network)
        if first is None:
            first = ckpt
        elif single != _single(first.network):
            raise ValueError(f"{path}: network {single} is not {checkpoints[0]}'s {_single(first.network)}; an "
                             f"ensemble's members are one network with one configuration")
        elif ckpt.input != first.input:
            raise ValueError(f"{path}: input spec {ckpt.input} is not {checkpoints[0]}'s {first.input}; the members "
                             f"must take one input")
        members += unstack_members(ckpt.variables, ckpt.network["options"].get("members", 1))
        sources.append((os.fspath(path), ckpt.step))
    network = _single(first.network)
    network["options"]["members"] = len(members)
    network = models.describe(models.build_network(network))  # validated and normalised
    config = dict(first.config or {}, ensemble_of=[{"checkpoint": c, "step": s} for c, s in sources])
    variables = models.stack_members(members)
    write_directory_atomically(out, lambda tmp: save_variables(tmp, variables, network, config=config,
                                                               input=first.input))
    return JoinReport(out=out, network=network, members=tuple(sources))


__all__ = ["JoinReport", "join_checkpoints"]
