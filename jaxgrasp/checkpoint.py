"""Checkpoints: the only module that talks to orbax.

A checkpoint directory (e.g. ``checkpoints/cornell.ckpt``) is an orbax ``CheckpointManager`` root with one
numbered sub-directory per saved step. Each step holds up to six items:

- ``variables``: ``{'params', 'batch_stats'}``, everything needed to run the network;
- ``train``: optimiser state, step, epoch and PRNG key, needed only to resume training;
- ``network``: JSON ``{'name': ..., 'options': {...}}`` from which ``jaxgrasp.models.build`` rebuilds the net;
- ``config``: JSON of the full run configuration;
- ``data``: JSON holding the data iterator state, so a resumed run sees exactly the batches it would have;
- ``input``: JSON of the input spec the network was trained on (``jaxgrasp.frames.InputSpec``), so that the
  camera side needs nothing of the training configuration.

Only ``variables`` and ``network`` are required: ``train.import_torch`` writes just those. Fine-tuning,
evaluation, export and detection all read a checkpoint through ``read_checkpoint``, one step by one rule
(the best by validation accuracy, else the latest); only resuming a run reads its training state.

Writes are atomic: orbax writes each step into a temporary directory and renames it when complete, so a run
killed during a save leaves the previous step readable. Saves are asynchronous; ``close()`` (or the context
manager) waits for them. Once orbax has finished a step, ``MANIFEST`` (size and sha256 of every file of the
step) is written into it, last: a reader tells a damaged step (a file truncated, changed or gone) from a tree
that does not fit, and ``read_checkpoint`` and resuming fall back to the newest readable step, naming the
damaged one and why. A step without a manifest (older runs, imports killed before it) is read as it is and
counts as damaged only when orbax cannot read it. A full disk is one ``CheckpointError`` naming the directory
and the space needed, with orbax's temporary folder removed. Paths are made absolute here because orbax fails
on relative ones only inside its background thread.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import time
from typing import Any, Mapping

import jax
import numpy as np
import orbax.checkpoint as ocp
from orbax.checkpoint import checkpoint_managers as ocp_policies

from jaxgrasp import models  # models never import checkpoint
from jaxgrasp.checkpoint_files import (  # noqa: F401 - re-exported API
    CheckpointError,
    DamagedCheckpointError,
    _damage_as_error,
    _disk_full,
    _warn,
    check_tree_matches,
    set_aside,
    step_damage,
    write_manifest,
)

ITEMS = ("variables", "train", "network", "config", "data", "input")
_ARRAY_ITEMS = ("variables", "train")


class CheckpointStore:
    """One run's checkpoints: keep the best ``keep_best`` by ``metric`` and always the latest.

    ``metric`` is a key of the metrics dict passed to ``save`` (higher is better); steps saved without metrics
    count only as "latest".
    """

    def __init__(self, directory: str | os.PathLike, *, keep_best: int = 3, metric: str = "val_accuracy",
                 read_only: bool = False):
        self.directory = pathlib.Path(directory).expanduser().absolute()
        if read_only and not self.directory.is_dir():
            raise CheckpointError(f"{self.directory}: no such checkpoint directory")
        self.metric = metric
        policy = ocp_policies.AnyPreservationPolicy([
            ocp_policies.LatestN(n=1),
            ocp_policies.BestN(get_metric_fn=lambda m: m[metric], n=keep_best,
                               keep_checkpoints_without_metrics=False),
        ])
        options = ocp.CheckpointManagerOptions(
            preservation_policy=policy,
            best_fn=lambda m: m[metric],
            best_mode="max",
            create=not read_only,
            read_only=read_only,
            cleanup_tmp_directories=not read_only,
        )
        handlers = {name: (ocp.StandardCheckpointHandler() if name in _ARRAY_ITEMS else ocp.JsonCheckpointHandler())
                    for name in ITEMS}
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_handlers=handlers)
        self._read_only = read_only
        self._unrecorded: list[int] = []  # saved steps whose manifest is not written yet
        self._pending_bytes = 0

    # -- writing -------------------------------------------------------------------------------------------
    def save(self, step: int, *, variables: Mapping[str, Any], network: Mapping[str, Any],
             train: Mapping[str, Any] | None = None, config: Mapping[str, Any] | None = None,
             data: Mapping[str, Any] | None = None, input: Mapping[str, Any] | None = None,
             metrics: Mapping[str, float] | None = None) -> None:
        """Start an asynchronous, atomic save of one step (``close``/``wait`` to finish it)."""
        items = {
            "variables": ocp.args.StandardSave(dict(variables)),
            "network": ocp.args.JsonSave(dict(network)),
        }
        if train is not None:
            items["train"] = ocp.args.StandardSave(dict(train))
        for name, item in (("config", config), ("data", data), ("input", input)):
            if item is not None:
                items[name] = ocp.args.JsonSave(_jsonable(item))
        metrics = None if metrics is None else {k: float(v) for k, v in metrics.items()}
        self.wait()  # orbax would wait too; here the previous step's manifest is written first
        self._pending_bytes = sum(np.asarray(leaf).nbytes for tree in (variables, train or {})
                                  for leaf in jax.tree_util.tree_leaves(tree))
        with self._reporting_full_disk(step):
            self._manager.save(int(step), args=ocp.args.Composite(**items), metrics=metrics, force=True)
        self._unrecorded.append(int(step))

    def delete(self, step: int) -> None:
        self.wait()
        self._manager.delete(int(step))

    def wait(self) -> None:
        """Wait for the saves in flight, then write their manifests."""
        with self._reporting_full_disk(self._unrecorded[-1] if self._unrecorded else None):
            self._manager.wait_until_finished()
            for step in self._unrecorded:  # one writer: process 0, after orbax has committed the step
                if jax.process_index() == 0 and (self.directory / str(step)).is_dir():
                    write_manifest(self.directory / str(step))
        self._unrecorded = []

    def close(self) -> None:
        try:
            self.wait()
        finally:
            self._manager.close()

    class _FullDisk:
        def __init__(self, store: "CheckpointStore", step):
            self.store, self.step = store, step

        def __enter__(self):
            return self

        def __exit__(self, kind, exc, tb):
            if exc is None or not _disk_full(exc):
                return False
            store = self.store
            for tmp in store.directory.glob("*.orbax-checkpoint-tmp*"):
                shutil.rmtree(tmp, ignore_errors=True)
            store._unrecorded = []
            free = shutil.disk_usage(store.directory).free
            raise CheckpointError(
                f"{store.directory}: the disk is full: saving step {self.step} needs about "
                f"{store._pending_bytes / 2**20:.1f} MiB, {free / 2**20:.1f} MiB are free; the unfinished step "
                "was removed and the earlier steps are intact") from None

    def _reporting_full_disk(self, step) -> "CheckpointStore._FullDisk":
        return CheckpointStore._FullDisk(self, step)

    def __enter__(self) -> "CheckpointStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- reading -------------------------------------------------------------------------------------------
    def steps(self) -> list[int]:
        return list(self._manager.all_steps())

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def best_step(self) -> int | None:
        return self._manager.best_step()

    def resolve(self, step: int | str | None) -> int:
        """The step that ``step`` names: an int (checked), None or "latest", or "best" (by validation
        accuracy; the latest when none was recorded, as for an import, which has no metrics)."""
        if step in (None, "latest"):
            resolved = self.latest_step()
        elif step == "best":
            resolved = self.best_step() if self.best_step() is not None else self.latest_step()
        else:
            resolved = int(step)
            if resolved not in self.steps():
                raise CheckpointError(f"{self.directory}: no step {resolved}; saved steps are {self.steps()}")
        if resolved is None:
            raise CheckpointError(f"{self.directory}: holds no finished checkpoint")
        return resolved

    def damage(self, step: int) -> str | None:
        """Why `step` is damaged (per its manifest), None when it reads as intact."""
        step_dir = self.directory / str(step)
        if not step_dir.is_dir():
            return "its folder is gone"
        return step_damage(step_dir)

    def newest_readable_step(self, *, say=_warn) -> int:
        """The newest step that is not damaged; each damaged newer one is named with its reason, and moved
        out of the way when the store is writable (a resumed run will save that step number again)."""
        for step in sorted(self.steps(), reverse=True):
            reason = self.damage(step)
            if reason is None:
                return step
            note = ""
            if not self._read_only:
                aside = self.directory.with_name(f"{self.directory.name}.damaged-step-{step}-"
                                                 f"{time.strftime('%Y%m%d-%H%M%S')}")
                (self.directory / str(step)).rename(aside)
                self._manager.reload()
                note = f"; moved it to {aside}"
            say(f"{self.directory}/{step} is damaged: {reason}; using an earlier step{note}")
        raise DamagedCheckpointError(f"{self.directory}: holds no readable checkpoint")

    def _has_item(self, step: int, item: str) -> bool:
        return (self.directory / str(step) / item).exists()

    def read_json(self, item: str, step: int | str | None = None) -> dict | None:
        """The ``network``, ``config``, ``data`` or ``input`` JSON item, or None when that step did not save it."""
        resolved = self.resolve(step)
        if not self._has_item(resolved, item):
            return None
        out = self._manager.restore(resolved, args=ocp.args.Composite(**{item: ocp.args.JsonRestore()}))
        return out[item]

    def restore_variables(self, target: Mapping[str, Any], step: int | str | None = None) -> dict:
        """Restore ``{'params', 'batch_stats'}`` into the structure of ``target`` (e.g. a fresh init).

        A stored tree that differs from ``target`` is an error naming the first mismatched path.
        """
        resolved = self.resolve(step)
        self._check(resolved, "variables", target)
        with _damage_as_error(self.directory, resolved, "variables"):
            out = self._manager.restore(resolved, args=ocp.args.Composite(
                variables=ocp.args.StandardRestore(_abstract(target))))
        return dict(out["variables"])

    def restore_train(self, target: Mapping[str, Any], step: int | str | None = None) -> dict:
        """Restore the optimiser state, step, epoch and key saved for resuming."""
        resolved = self.resolve(step)
        if not self._has_item(resolved, "train"):
            raise CheckpointError(f"{self.directory}/{resolved}: holds no training state (not resumable)")
        self._check(resolved, "train", target)
        with _damage_as_error(self.directory, resolved, "train"):
            out = self._manager.restore(resolved, args=ocp.args.Composite(
                train=ocp.args.StandardRestore(_abstract(target))))
        return dict(out["train"])

    def _check(self, step: int, item: str, target: Any) -> None:
        reason = self.damage(step)
        if reason is not None:
            raise DamagedCheckpointError(f"{self.directory}/{step} is damaged: {reason}")
        with _damage_as_error(self.directory, step, item):
            stored = self._manager.item_metadata(step)[item]
            if stored is None:
                raise DamagedCheckpointError(f"{self.directory}/{step}/{item}: its metadata is gone")
        stored_tree = getattr(stored, "tree", stored)
        check_tree_matches(stored_tree, target, what=f"the checkpoint's {item}", where=f"{self.directory}/{step}")


def _abstract(tree: Any) -> Any:
    return jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, tree)


def _jsonable(obj: Any) -> Any:
    """Round-trip through json so tuples, numpy scalars and paths are stored as plain JSON."""
    def default(o):
        if isinstance(o, (np.integer, np.floating, np.bool_)):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (pathlib.Path, os.PathLike)):
            return os.fspath(o)
        if isinstance(o, bytes):
            return o.decode("utf-8")
        raise TypeError(f"cannot store {type(o).__name__} in a checkpoint's JSON")
    return json.loads(json.dumps(obj, default=default))


def save_variables(directory: str | os.PathLike, variables: Mapping[str, Any], network: Mapping[str, Any],
                   *, step: int = 0, config: Mapping[str, Any] | None = None,
                   input: Mapping[str, Any] | None = None) -> pathlib.Path:
    """Write a checkpoint holding only network and variables (imports, exports, fine-tuning inits)."""
    with CheckpointStore(directory) as store:
        store.save(step, variables=variables, network=network, config=config, input=input)
    return store.directory


def pretrained_checkpoint(name: str) -> pathlib.Path:
    """The checkpoint directory of a model shipped in `jaxgrasp.pretrained`, written into the cache on first
    use (sha256 checked, atomically: a directory renamed into place) and reused after."""
    from jaxgrasp import pretrained

    model = pretrained.get(name)
    target = pretrained.cache_root() / "pretrained" / f"{model.name}-{model.sha256[:12]}.ckpt"
    if target.is_dir():
        return target
    _, variables = pretrained.load_variables(model.name)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    save_variables(tmp, variables, dict(model.network), config=pretrained.checkpoint_config(model),
                   input=dict(model.input))
    try:
        os.rename(tmp, target)
    except OSError:  # another process finished first: use its copy
        shutil.rmtree(tmp, ignore_errors=True)
        if not target.is_dir():
            raise
    return target


def resolve(directory: str | os.PathLike) -> pathlib.Path:
    """A checkpoint directory, or 'pretrained:NAME' (a model shipped with the package) -> its directory."""
    from jaxgrasp.pretrained import name_of

    name = name_of(directory)
    return pathlib.Path(directory) if name is None else pretrained_checkpoint(name)


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """One step of a checkpoint directory, as ``read_checkpoint`` returns it."""

    directory: pathlib.Path
    step: int
    network: dict  # {'name', 'options'}: models.build(**network) rebuilds the net
    variables: dict | None  # {'params', 'batch_stats'}; None when read with variables=False
    config: dict | None  # the run's configuration, None for an import
    input: dict | None  # the recorded input spec (jaxgrasp.frames.InputSpec.to_dict()), None before it existed


def read_checkpoint(directory: str | os.PathLike, step: int | str | None = "best", *,
                    variables: bool = True, say=_warn) -> Checkpoint:
    """The one way to read a checkpoint: network, variables, config and input spec of one step, opened once.

    ``step``: "best" (also None; the best step by validation accuracy, else the latest: an import has one
    step and no metrics), "latest" or an int. The variables are restored into the abstract variables of
    the checkpoint's own network; ``variables=False`` reads only the JSON items. When the step that "best" or
    "latest" names is damaged, the newest readable step is read instead and `say` gets one line naming the
    damaged step and why; a damaged step asked for by number is an error. ``directory`` may be
    'pretrained:NAME' (`resolve`).
    """
    if isinstance(step, str) and step not in ("best", "latest"):
        try:
            step = int(step)
        except ValueError:
            raise CheckpointError(f"--step must be best, latest or a step number, got {step!r}") from None
    store = CheckpointStore(resolve(directory), read_only=True)
    try:
        resolved = store.resolve("best" if step is None else step)
        candidates = [resolved] if isinstance(step, int) else \
            [resolved] + [s for s in sorted(store.steps(), reverse=True) if s != resolved]
        for n, candidate in enumerate(candidates):
            try:
                return _read_step(store, candidate, variables)
            except DamagedCheckpointError as exc:
                if n + 1 == len(candidates):
                    raise
                say(f"{exc}; reading step {candidates[n + 1]} instead")
    finally:
        store.close()


def _read_step(store: CheckpointStore, resolved: int, variables: bool) -> Checkpoint:
    reason = store.damage(resolved)
    if reason is not None:
        raise DamagedCheckpointError(f"{store.directory}/{resolved} is damaged: {reason}")
    with _damage_as_error(store.directory, resolved, "network"):
        network = store.read_json("network", resolved)
        if network is None:
            raise CheckpointError(f"{store.directory}/{resolved}: holds no 'network' item; cannot tell which net "
                                  "to build")
    restored = None
    if variables:
        model = models.build(network["name"], **network.get("options", {}))
        restored = store.restore_variables(models.abstract_variables(model), resolved)
    with _damage_as_error(store.directory, resolved, "config"):
        config, spec = store.read_json("config", resolved), store.read_json("input", resolved)
    return Checkpoint(directory=store.directory, step=int(resolved), network=network, variables=restored,
                      config=config, input=spec)


def latest_step(directory: str | os.PathLike) -> int | None:
    """The latest finished step in ``directory``, None when it holds none (or does not exist)."""
    if not pathlib.Path(directory).is_dir():
        return None
    with CheckpointStore(directory, read_only=True) as store:
        return store.latest_step()
