"""The files of a checkpoint, without orbax: the manifest written with each step (the size and sha256 of
every file) that tells a damaged step from a tree that does not fit, a full disk, and setting an earlier run
aside. `jaxgrasp.checkpoint` uses these; its errors are defined here and re-exported there."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import pathlib
import sys
import time
from typing import Any

import numpy as np

from jaxgrasp.paths import flatten

MANIFEST = "jaxgrasp_manifest.json"


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable, or does not fit the tree it is restored into."""


class DamagedCheckpointError(CheckpointError):
    """A step whose files are not those its manifest records, or that orbax cannot read."""


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def _file_digest(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(step_dir: pathlib.Path) -> None:
    """Record the size and sha256 of every file of a finished step (written atomically, last)."""
    # Process 0 writes it (`CheckpointStore.wait`); the pid in the temporary name and the unlisted manifest
    # files keep two writers (a second store on the same folder) from racing on one name.
    files = {str(f.relative_to(step_dir)): [f.stat().st_size, _file_digest(f)]
             for f in sorted(step_dir.rglob("*")) if f.is_file() and not f.name.startswith(MANIFEST)}
    tmp = step_dir / f"{MANIFEST}.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"version": 1, "files": files}))
    os.replace(tmp, step_dir / MANIFEST)


def step_damage(step_dir: pathlib.Path) -> str | None:
    """Why a step is damaged according to its manifest (the first bad file), None when it is intact or has
    no manifest."""
    try:
        manifest = json.loads((step_dir / MANIFEST).read_text())["files"]
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError) as exc:
        return f"its manifest {MANIFEST} is unreadable ({exc})"
    for name, (size, digest) in manifest.items():
        path = step_dir / name
        if not path.is_file():
            return f"{name} is missing"
        actual = path.stat().st_size
        if actual != size:
            return f"{name} has {actual} bytes, {size} were written"
        if _file_digest(path) != digest:
            return f"{name} has changed since it was written (sha256)"
    return None


def _disk_full(exc: BaseException) -> bool:
    while exc is not None:
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC or "No space left" in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False



class _damage_as_error:
    """Orbax's and TensorStore's many exceptions for unreadable files as one DamagedCheckpointError line."""

    def __init__(self, directory: pathlib.Path, step: int, item: str):
        self.where = f"{directory}/{step}/{item}"

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if exc is None or isinstance(exc, CheckpointError) or not isinstance(exc, Exception):
            return False
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:300]
        raise DamagedCheckpointError(f"{self.where} is unreadable: {type(exc).__name__}: {first}") from exc



def set_aside(*directories: str | os.PathLike) -> list[tuple[pathlib.Path, pathlib.Path]]:
    """Rename each non-empty directory to '<name>.old-<time>' (the (old, new) pairs): a fresh run into a
    directory that holds an earlier one would mix the steps of two runs, which breaks the later saves (orbax
    refuses a step that exists) and the best-step choice, and deleting finished work is not ours to do."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    moved = []
    for path in map(pathlib.Path, directories):
        if path.exists() and any(path.iterdir()):
            aside, n = path.with_name(f"{path.name}.old-{stamp}"), 1
            while aside.exists():  # two runs in one second
                aside, n = path.with_name(f"{path.name}.old-{stamp}-{n}"), n + 1
            path.rename(aside)
            moved.append((path, aside))
    return moved


def _leaf_shapes(tree: Any) -> dict[str, tuple]:
    return {path: tuple(getattr(leaf, "shape", np.shape(leaf))) for path, leaf in flatten(tree).items()}


def check_tree_matches(stored: Any, target: Any, *, what: str, where: str) -> None:
    """Raise CheckpointError naming the first path where two trees differ in structure or shape."""
    stored_shapes, target_shapes = _leaf_shapes(stored), _leaf_shapes(target)
    for path in sorted(set(stored_shapes) | set(target_shapes)):
        if path not in stored_shapes:
            raise CheckpointError(f"{where}: {what} has no parameter {path!r} that the target network expects")
        if path not in target_shapes:
            raise CheckpointError(f"{where}: {what} has parameter {path!r} that the target network lacks")
        if stored_shapes[path] != target_shapes[path]:
            raise CheckpointError(
                f"{where}: {what} parameter {path!r} has shape {stored_shapes[path]}, "
                f"the target network expects {target_shapes[path]}"
            )
