"""Transfer learning as pure functions on variable trees: path patterns, loading a pretrained checkpoint into a
fresh init, freeze labels and the optimiser that honours them.

Paths. Every leaf of ``{'params': ..., 'batch_stats': ...}`` has a path such as
``'params/fire2/squeeze/conv/kernel'`` or ``'batch_stats/fire2/squeeze/bn/mean'`` (collection first).

Patterns. A pattern is a Python regular expression. It selects a leaf when it matches, with
``re.fullmatch``, the leaf's path *inside its collection* ('fire2/squeeze/conv/kernel') or a leading run of
that path's '/'-separated parts. So ``'fire2'`` selects everything in fire2 (params and statistics) but not
a 'fire20'; ``'fire[2-5]'`` selects fire2..fire5; ``'.*/bn'`` every BatchNorm; ``'.*/kernel'`` every conv
kernel; ``'stem/conv/bias'`` one leaf. A pattern that begins with ``params/`` or ``batch_stats/`` is matched
against the full path instead, so it reaches one collection only (``'batch_stats/.*'``). Anywhere a list of
patterns is taken, an item may also be the name of a preset:

==========  ===========================================================================================
backbone    stem, fire2..fire9, cbam1, cbam2 (what the pretrained feature extractor is)
early       stem, cbam1, fire2..fire7: the backbone without its top (fire8, fire9, cbam2), what
            ``train.finetune`` freezes by default, so the top can adapt to the new scenes
head        conv10, aspp, pos_output, cos_output, sin_output, width_output, angle_output
none        nothing
all         everything
==========  ===========================================================================================

Loading. ``load_pretrained(checkpoint, target, dont_load=...)`` starts from ``target`` (a fresh init) and
copies every leaf the checkpoint also has, unless ``dont_load`` selects it; a leaf whose shape differs is
a ``TransferError`` naming its path unless ``dont_load`` selects it. Target leaves the checkpoint lacks (e.g.
CBAM and ASPP when the authors' SqueezeNet initialises a cbam-aspp-squeezenet) keep their fresh values and
are reported as re-initialised; checkpoint leaves the target lacks are reported as left out.

Freezing. ``param_labels`` gives the label tree ('trainable' / 'frozen' / 'thawing') and
``masked_optimizer`` wraps an optax optimiser in ``optax.multi_transform`` so frozen parameters get exactly
zero updates and no optimiser state; 'thawing' leaves are frozen (their optimiser state held at its init)
until the caller switches to the ``thawed=True`` optimiser, which trains them from that fresh state. Both
have one opt_state structure, so switching and resuming need no surgery on it. Frozen BatchNorm layers must also run on their running
statistics: ``frozen_batchnorm`` gives the ``frozen_bn`` tuple for the network
(``model.clone(frozen_bn=...)``).
"""

from __future__ import annotations

import dataclasses
import os
import re
from typing import Any, Iterable, Mapping

import jax
import numpy as np
import optax

from jaxgrasp.paths import flatten, matches, unflatten

PRESETS: dict[str, tuple[str, ...]] = {
    "backbone": ("stem", "fire[2-9]", "cbam[12]"),
    "early": ("stem", "cbam1", "fire[2-7]"),
    "head": ("conv10", "aspp", "pos_output", "cos_output", "sin_output", "width_output", "angle_output"),
    "none": (),
    "all": (".*",),
}
TRAINABLE, FROZEN, THAWING = "trainable", "frozen", "thawing"


class TransferError(ValueError):
    """A pattern, checkpoint or tree that does not fit the transfer asked for; names the path at fault."""


# -------------------------------------------------------------------------------------------- patterns
def expand_patterns(patterns: str | Iterable[str] | None) -> tuple[str, ...]:
    """Presets replaced by their patterns; every pattern checked to compile. None or () selects nothing."""
    if patterns is None:
        return ()
    if isinstance(patterns, str):
        patterns = (patterns,)
    out: list[str] = []
    for item in patterns:
        if not isinstance(item, str):
            raise TransferError(f"a pattern is a string (a preset {sorted(PRESETS)} or a regular expression), "
                                f"got {item!r}")
        if item in PRESETS:
            out.extend(PRESETS[item])
            continue
        try:
            re.compile(item)
        except re.error as exc:
            raise TransferError(f"pattern {item!r} is not a regular expression ({exc}); presets are "
                                f"{sorted(PRESETS)}") from None
        out.append(item)
    return tuple(dict.fromkeys(out))


def select(variables: Mapping[str, Any], patterns: str | Iterable[str] | None) -> list[str]:
    """Full paths of the leaves of ``variables`` that ``patterns`` (presets allowed) select, in tree order."""
    pats = expand_patterns(patterns)
    return [p for p in flatten(variables) if matches(p, pats)]


# --------------------------------------------------------------------------------------------- loading
@dataclasses.dataclass(frozen=True)
class LoadReport:
    """What ``load_pretrained`` did, by full leaf path."""

    source: str
    loaded: tuple[str, ...]
    reinitialised: tuple[str, ...]  # kept from the fresh init: not_loaded + absent
    not_loaded: tuple[str, ...]  # in both, but selected by dont_load
    absent: tuple[str, ...]  # in the target only
    left_out: tuple[str, ...]  # in the checkpoint only

    def summary(self) -> str:
        """Counts plus the modules of each group, one line each (for logs)."""
        def modules(paths):
            names = list(dict.fromkeys(p.split("/")[1] for p in paths))
            return ", ".join(names) if names else "-"
        return "\n".join([
            f"loaded {len(self.loaded)} leaves from {self.source} ({modules(self.loaded)})",
            f"re-initialised {len(self.reinitialised)}: by pattern {len(self.not_loaded)} "
            f"({modules(self.not_loaded)}), absent from the checkpoint {len(self.absent)} ({modules(self.absent)})",
            f"left out {len(self.left_out)} checkpoint leaves the network lacks ({modules(self.left_out)})",
        ])


def load_pretrained(pretrained: Mapping[str, Any], target_variables: Mapping[str, Any],
                    dont_load: str | Iterable[str] | None = (), *, source: str = "the given variables"
                    ) -> tuple[dict, LoadReport]:
    """``target_variables`` (a fresh init) with every leaf of the ``pretrained`` variables tree it shares
    copied in: a pure function on trees (big_vision's ``merge_params``); ``source`` names the tree in the
    report and the errors (``jaxgrasp.checkpoint.read_checkpoint`` reads one from a directory).

    ``dont_load`` (patterns or presets) selects leaves to keep from the fresh init. A shared leaf of another
    shape that ``dont_load`` does not select is a ``TransferError`` naming its path. Values take the
    target's dtype.
    """
    source_name, source = source, flatten(pretrained)
    target = flatten(target_variables)
    skip = expand_patterns(dont_load)
    out, loaded, not_loaded, absent = {}, [], [], []
    for path, fresh in target.items():
        if matches(path, skip):
            out[path] = fresh
            (not_loaded if path in source else absent).append(path)
            continue
        if path not in source:
            out[path] = fresh
            absent.append(path)
            continue
        value = source[path]
        if tuple(np.shape(value)) != tuple(np.shape(fresh)):
            raise TransferError(
                f"{source_name}: {path!r} has shape {tuple(np.shape(value))} in the checkpoint, the network "
                f"expects {tuple(np.shape(fresh))}; select it with a dont-load/--reinit pattern (e.g. "
                f"{path.split('/')[1]!r}) to initialise it afresh")
        out[path] = jax.numpy.asarray(value, dtype=fresh.dtype)
        loaded.append(path)
    left_out = [p for p in source if p not in target]
    report = LoadReport(source=source_name, loaded=tuple(loaded), reinitialised=tuple(not_loaded + absent),
                        not_loaded=tuple(not_loaded), absent=tuple(absent), left_out=tuple(left_out))
    return unflatten(out), report


# -------------------------------------------------------------------------------------------- freezing
def param_labels(params: Mapping[str, Any], freeze: str | Iterable[str] | None, *, thaw: bool = False) -> dict:
    """Label tree over a ``params`` tree: 'frozen' (or 'thawing' with ``thaw``) where ``freeze`` selects the
    leaf ('params/...' paths), 'trainable' elsewhere."""
    pats = expand_patterns(freeze)
    frozen = THAWING if thaw else FROZEN
    flat = flatten({"params": params})
    return unflatten({p[len("params/"):]: (frozen if matches(p, pats) else TRAINABLE) for p in flat})


def trainable_mask(labels: Mapping[str, Any], *, thawed: bool = False) -> dict:
    """Bool tree: True where a leaf is trained (trainable, or thawing once ``thawed``)."""
    ok = (TRAINABLE, THAWING) if thawed else (TRAINABLE,)
    return jax.tree_util.tree_map(lambda label: label in ok, dict(labels))


def hold(inner: optax.GradientTransformation) -> optax.GradientTransformation:
    """``inner``'s state, initialised and carried unchanged, with zero updates: a thawing group before it
    thaws (the same state tree as ``inner``, so the optimiser state keeps its structure when it thaws)."""

    def update(updates, state, params=None):
        del params
        return jax.tree_util.tree_map(jax.numpy.zeros_like, updates), state

    return optax.GradientTransformation(inner.init, update)


def masked_optimizer(tx: optax.GradientTransformation, labels: Mapping[str, Any], *,
                     thaw_tx: optax.GradientTransformation | None = None, thawed: bool = False
                     ) -> optax.GradientTransformation:
    """``tx`` for trainable leaves, exact zeros (and no state) for frozen ones; thawing leaves get
    ``thaw_tx`` (default ``tx``) when ``thawed``, else zeros while its state is held (``hold``).

    The thawed and the unthawed optimisers have the same state tree (the thawing group's state is its fresh
    init until it thaws), so a run switches from one to the other, and resumes in either, with one
    opt_state. With every leaf trainable it returns ``tx`` itself, so runs without freezing keep their tree.
    """
    used = set(jax.tree_util.tree_leaves(dict(labels)))
    unknown = used - {TRAINABLE, FROZEN, THAWING}
    if unknown:
        raise TransferError(f"labels must be {TRAINABLE!r}, {FROZEN!r} or {THAWING!r}, got {sorted(unknown)}")
    if used <= {TRAINABLE}:
        return tx
    thaw_tx = thaw_tx or tx
    transforms = {TRAINABLE: tx, FROZEN: optax.set_to_zero(), THAWING: thaw_tx if thawed else hold(thaw_tx)}
    return optax.multi_transform({k: v for k, v in transforms.items() if k in used}, dict(labels))


def frozen_batchnorm(variables: Mapping[str, Any], freeze: str | Iterable[str] | None) -> tuple[str, ...]:
    """The ``frozen_bn`` module patterns for a network whose ``freeze`` patterns are given: every BatchNorm
    whose statistics (``batch_stats/.../mean`` and ``var``) ``freeze`` selects. A top-level module whose
    BatchNorms are all frozen is named once ('fire2'); others by their exact BN path. Mean selected but var
    not (or the reverse) is a TransferError: a BN cannot be half frozen."""
    pats = expand_patterns(freeze)
    stats = [p for p in flatten(variables) if p.startswith("batch_stats/")]
    by_module: dict[str, list[bool]] = {}
    for path in stats:
        module = path[len("batch_stats/"):].rsplit("/", 1)[0]
        by_module.setdefault(module, []).append(matches(path, pats))
    frozen = []
    for module, flags in by_module.items():
        if any(flags) and not all(flags):
            raise TransferError(f"freeze patterns {pats} select some but not all statistics of BatchNorm "
                                f"{module!r}; freeze its mean and var together (e.g. pattern {module!r})")
        if all(flags):
            frozen.append(module)
    out: list[str] = []
    for top in dict.fromkeys(m.split("/")[0] for m in by_module):
        mods = [m for m in by_module if m.split("/")[0] == top]
        if all(m in frozen for m in mods):
            out.append(re.escape(top))
        else:
            out.extend(re.escape(m) for m in mods if m in frozen)
    return tuple(out)


# ------------------------------------------------------------------------------------------ inspection
@dataclasses.dataclass(frozen=True)
class LeafRow:
    path: str
    shape: tuple[int, ...]
    count: int
    status: str  # trainable | frozen


def leaf_rows(variables: Mapping[str, Any], freeze: str | Iterable[str] | None = None) -> list[LeafRow]:
    """One row per leaf: full path, shape, number of scalars, frozen or trainable under ``freeze``."""
    pats = expand_patterns(freeze)
    return [LeafRow(p, tuple(np.shape(v)), int(np.prod(np.shape(v))), FROZEN if matches(p, pats) else TRAINABLE)
            for p, v in flatten(variables).items()]


def rows_text(rows: Iterable[LeafRow]) -> str:
    rows = list(rows)
    width = max([len("path")] + [len(r.path) for r in rows])
    lines = [f"{'path':<{width}}  {'shape':<16}  {'count':>8}  status", "-" * (width + 38)]
    lines += [f"{r.path:<{width}}  {str(r.shape):<16}  {r.count:>8,}  {r.status}" for r in rows]
    for status in (TRAINABLE, FROZEN):
        chosen = [r for r in rows if r.status == status]
        lines.append(f"{status}: {len(chosen)} leaves, {sum(r.count for r in chosen):,} scalars")
    return "\n".join(lines)


def relative_change(before: Mapping[str, Any], after: Mapping[str, Any], depth: int = 2) -> list[dict]:
    """Per subtree (the first ``depth`` parts of the full path: 'params/fire2'), the relative change
    ``||after - before|| / ||before||`` over the leaves both trees hold with the same shape (float64)."""
    a, b = flatten(before), flatten(after)
    groups: dict[str, list[float]] = {}
    for path, x in a.items():
        if path not in b or np.shape(b[path]) != np.shape(x):
            continue
        key = "/".join(path.split("/")[:depth])
        x64, y64 = np.asarray(x, np.float64), np.asarray(b[path], np.float64)
        acc = groups.setdefault(key, [0.0, 0.0, 0])
        acc[0] += float(np.sum((y64 - x64) ** 2))
        acc[1] += float(np.sum(x64 ** 2))
        acc[2] += 1
    return [{"subtree": k, "leaves": int(n), "relative_change": float(np.sqrt(d) / max(np.sqrt(s), 1e-12)),
             "unchanged": d == 0.0} for k, (d, s, n) in groups.items()]


__all__ = [
    "COLLECTIONS", "FROZEN", "LeafRow", "LoadReport", "PRESETS", "THAWING", "TRAINABLE", "TransferError",
    "expand_patterns", "flatten", "frozen_batchnorm", "leaf_rows", "load_pretrained", "masked_optimizer",
    "hold", "matches", "param_labels", "read_checkpoint", "read_network", "relative_change", "rows_text", "select",
    "trainable_mask", "unflatten",
]
