"""Transfer learning as pure functions on variable trees: patterns and presets, loading pretrained leaves into a
fresh init, and freezing; ``plan`` takes every transfer decision of a run in one call.

Patterns. A pattern is a Python regular expression over parameter paths, selecting a leaf by the rule of
``jaxgrasp.paths`` (``'fire2'`` selects everything in fire2, params and statistics, but not a 'fire20';
``'fire[2-5]'`` fire2..fire5; ``'.*/bn'`` every BatchNorm; ``'stem/conv/bias'`` one leaf;
``'batch_stats/.*'`` one collection only). Anywhere a list of patterns is taken, an item may also be the name
of a preset:

    ==========  ===========================================================================================
    backbone    stem, fire2..fire9, cbam1, cbam2 (what the pretrained feature extractor is)
    early       stem, cbam1, fire2..fire7: the backbone without its top (fire8, fire9, cbam2), what
                ``train.finetune`` freezes by default, so the top can adapt to the new scenes
    head        conv10, aspp, pos_output, cos_output, sin_output, width_output, angle_output
    none        nothing
    all         everything
    ==========  ===========================================================================================

Loading. ``load_pretrained(pretrained, target, dont_load=...)`` starts from ``target`` (a fresh init) and
copies every leaf the pretrained tree also has, unless ``dont_load`` selects it; a leaf whose shape differs
is a ``TransferError`` naming its path unless ``dont_load`` selects it. Target leaves the checkpoint lacks
(e.g. CBAM and ASPP when the authors' SqueezeNet initialises a cbam-aspp-squeezenet) keep their fresh values
and are reported as re-initialised; checkpoint leaves the target lacks are reported as left out.

Freezing is the optimiser's mask (kauldron's ``partial_updates``). ``param_labels`` labels every parameter
'trainable', 'frozen' or 'thawing'; ``masked_optimizer`` wraps the optimiser in ``optax.multi_transform`` so
frozen parameters get exactly zero updates and no optimiser state, and thawing ones get zero updates, with
their optimiser state held at its init, until the update is called with ``thawed=True``, from which they
train from that fresh state. One optimiser and one state tree serve the whole run, so the thaw and resuming
on either side of it need no surgery. ``thawed`` is a static Python flag, not a step count compared on the
device: while it is False the step never reads the gradients of the frozen part, so XLA does not compute
them (a traced condition would keep the whole backward pass alive, about three times the frozen step's
cost). BatchNorm statistics are not parameters: a frozen BatchNorm runs on (and keeps) its running
statistics through the network's static ``frozen_bn`` (``frozen_batchnorm`` computes it; the loop sets it
while the freeze lasts).
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any, Iterable, Mapping

import jax
import jax.numpy as jnp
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


def masked_optimizer(tx: optax.GradientTransformation, labels: Mapping[str, Any], *,
                     thaw_tx: optax.GradientTransformation | None = None) -> optax.GradientTransformation:
    """``tx`` for trainable leaves, exact zeros (and no state) for frozen ones, and for thawing ones zeros
    (their state held at its init) until ``update(..., thawed=True)``, then ``thaw_tx`` (default ``tx``)
    from that fresh state. ``thawed`` is static (module docstring); it defaults to False.

    With every leaf trainable it returns ``tx`` itself, so runs without freezing keep their state tree.
    """
    used = set(jax.tree_util.tree_leaves(dict(labels)))
    unknown = used - {TRAINABLE, FROZEN, THAWING}
    if unknown:
        raise TransferError(f"labels must be {TRAINABLE!r}, {FROZEN!r} or {THAWING!r}, got {sorted(unknown)}")
    if used <= {TRAINABLE}:
        return tx
    transforms = {TRAINABLE: tx, FROZEN: optax.set_to_zero(), THAWING: _held_until_thawed(thaw_tx or tx)}
    return optax.multi_transform({k: v for k, v in transforms.items() if k in used}, dict(labels))


def _held_until_thawed(inner: optax.GradientTransformation) -> optax.GradientTransformationExtraArgs:
    """``inner`` once updated with ``thawed=True``; before, zero updates and ``inner``'s state carried as it
    was initialised (the same state tree, so nothing changes shape at the thaw)."""

    def update(updates, state, params=None, *, thawed: bool = False, **extra_args):
        if thawed:
            return inner.update(updates, state, params)
        return jax.tree_util.tree_map(jnp.zeros_like, updates), state

    return optax.GradientTransformationExtraArgs(inner.init, update)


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


# ------------------------------------------------------------------------------------------------ plan
@dataclasses.dataclass(frozen=True)
class Plan:
    """Every transfer decision of one run (``plan``)."""

    variables: dict  # the starting variables: the fresh init with the pretrained leaves loaded
    labels: dict | None  # param_labels, None when nothing is frozen
    frozen_bn: tuple[str, ...]  # the network's frozen_bn while the freeze lasts
    report: LoadReport | None  # what was loaded, None without a pretrained tree
    thaw_epoch: int | None  # the epoch (0-based) from which the frozen part trains too; None: never
    thaw_step: int | None  # the optimiser step of that epoch's start (where the thawed schedule starts)
    notes: tuple[str, ...] = ()  # decisions worth a log line (re-initialised leaves that train although frozen)

    def thawed(self, epoch: int) -> bool:
        """Whether epoch ``epoch`` (0-based) trains every parameter with every BatchNorm on batch statistics."""
        return self.labels is None or (self.thaw_epoch is not None and epoch >= self.thaw_epoch)

    def trainable(self, epoch: int) -> dict | None:
        """The trainable mask of epoch ``epoch`` (None: everything trains)."""
        return None if self.thawed(epoch) else trainable_mask(self.labels)

    def summary(self) -> list[str]:
        """Log lines: what was loaded, what is frozen and until when."""
        lines = [self.report.summary()] if self.report is not None else []
        if self.labels is not None:
            flags = jax.tree_util.tree_leaves(trainable_mask(self.labels))
            lines.append(f"frozen: {flags.count(False)} of {len(flags)} parameter leaves and the BatchNorms of "
                         f"{', '.join(self.frozen_bn) or 'none'}"
                         + (f" (until epoch {self.thaw_epoch})" if self.thaw_epoch is not None else ""))
        return lines + list(self.notes)


def check_patterns_match(variables: Mapping[str, Any], **flags: Iterable[str]) -> None:
    """A TransferError naming the flag for each pattern (or preset) that selects no leaf of `variables`:
    `--freeze nosuchlayer` would otherwise freeze nothing, silently."""
    paths = list(flatten(variables))
    for flag, patterns in flags.items():
        for item in patterns or ():
            expanded = expand_patterns([item])
            if expanded and not any(matches(p, expanded) for p in paths):
                modules = ", ".join(dict.fromkeys(p.split("/")[1] for p in paths))
                raise TransferError(f"{flag} {item!r} matches none of the network's {len(paths)} leaves (its "
                                    f"modules: {modules})")


def _train_reinitialised(variables: Mapping[str, Any], freeze: tuple[str, ...], reinit) -> tuple[tuple, tuple]:
    """`freeze` without the leaves `reinit` initialises afresh (as exact paths), and the note saying so: a
    re-initialised leaf that stayed frozen would keep random values for the whole run."""
    fresh = set(select(variables, reinit))
    frozen = [p for p in flatten(variables) if matches(p, freeze)]
    trained = [p for p in frozen if p in fresh]
    if not trained:
        return freeze, ()
    modules = ", ".join(dict.fromkeys(p.split("/")[1] for p in trained))
    note = (f"re-initialised and therefore trained although --freeze selects them: {len(trained)} leaves "
            f"({modules})")
    return tuple(re.escape(p) for p in frozen if p not in fresh), (note,)


def plan(config: Any, variables: Mapping[str, Any], pretrained: Mapping[str, Any] | None = None, *,
         source: str = "the given variables") -> Plan:
    """The transfer of a run (``config``: a TrainConfig's ``reinit``, ``freeze``, ``unfreeze_after`` and
    ``batches_per_epoch``) onto the fresh ``variables``: ``pretrained`` (a variables tree, named ``source``)
    loaded except ``reinit``, the labels and frozen BatchNorms of ``freeze``, and the thaw."""
    report, notes = None, ()
    check_patterns_match(variables, **{"--freeze": config.freeze, "--reinit": config.reinit})
    if pretrained is not None:
        variables, report = load_pretrained(pretrained, variables, dont_load=config.reinit, source=source)
    freeze = expand_patterns(config.freeze)
    if pretrained is not None and freeze and config.reinit:
        freeze, notes = _train_reinitialised(variables, freeze, config.reinit)
    thaw = config.unfreeze_after is not None and bool(freeze)
    return Plan(variables=dict(variables),
                labels=param_labels(variables["params"], freeze, thaw=thaw) if freeze else None,
                frozen_bn=frozen_batchnorm(variables, freeze) if freeze else (),
                report=report,
                thaw_epoch=config.unfreeze_after if thaw else None,
                thaw_step=config.unfreeze_after * config.batches_per_epoch if thaw else None, notes=notes)


__all__ = [
    "FROZEN", "LoadReport", "PRESETS", "Plan", "THAWING", "TRAINABLE", "TransferError", "check_patterns_match",
    "expand_patterns",
    "frozen_batchnorm", "load_pretrained", "masked_optimizer", "param_labels", "plan", "select", "trainable_mask",
]
