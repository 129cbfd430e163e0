"""Train/val/test splits of a data set, and their JSON file, so that every result can name its exact split.

Two kinds, as in the grasping literature:

- image-wise: the sample names shuffled with a seeded generator, then cut by the fractions.
- object-wise: no object in two splits. Where samples carry object ids (multi-object Cornell, synthetic
  scenes), samples that share an id are joined into one group (connected components), the groups are
  shuffled with the seed and assigned whole. Samples without ids count as one object each. When no sample
  has ids (single-object Cornell, whose object labels are not part of the layout) the split follows GG-CNN:
  contiguous blocks in sample order, which keeps the consecutive views of one object together; the seed is
  then unused (still recorded). `grouping` in the file says which of the two happened. Ids numbered per
  scene (0..k-1 in every image) join everything into one group: that is refused with a ValueError rather
  than silently putting all samples in one split.

Cuts: split k ends at round(cumulative fraction * sample count); a group goes to the split that holds the
middle of its run of samples.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence

import numpy as np

from jaxgrasp.data.sample import DataError

SPLIT_KINDS = ("image", "object")
FILE_FORMAT = "jaxgrasp-split"
FILE_VERSION = 1
_DEFAULT_NAMES = {2: ("train", "val"), 3: ("train", "val", "test")}


def parse_fractions(fractions) -> dict[str, float]:
    """{split name: fraction} from a mapping, a sequence of 2 (train, val) or 3 (train, val, test) numbers,
    or text like '0.7/0.15/0.15'. Fractions must be >= 0 and sum to 1."""
    if isinstance(fractions, str):
        try:
            fractions = [float(v) for v in fractions.split("/")]
        except ValueError:
            raise ValueError(f"fractions {fractions!r}: expected numbers separated by '/', e.g. 0.7/0.15/0.15"
                             ) from None
    if isinstance(fractions, Mapping):
        out = {str(k): float(v) for k, v in fractions.items()}
    else:
        values = [float(v) for v in fractions]
        if len(values) not in _DEFAULT_NAMES:
            raise ValueError(f"fractions {values}: give 2 (train, val) or 3 (train, val, test) numbers, "
                             "or a mapping of split names")
        out = dict(zip(_DEFAULT_NAMES[len(values)], values))
    if not out or any(not np.isfinite(v) or v < 0 for v in out.values()):
        raise ValueError(f"fractions {out}: each must be a finite number >= 0")
    if abs(sum(out.values()) - 1.0) > 1e-6:
        raise ValueError(f"fractions {out} sum to {sum(out.values())}, expected 1")
    return out


def _cuts(fractions: dict[str, float], n: int) -> np.ndarray:
    return np.round(np.cumsum(list(fractions.values())) * n).astype(np.int64)


def _assign_runs(groups: list[list[int]], fractions: dict[str, float], n: int) -> list[int]:
    """Split index of each group, groups taken in the given order (see the module docstring)."""
    cuts, start, out = _cuts(fractions, n), 0, []
    for group in groups:
        middle = start + len(group) / 2
        out.append(min(int(np.searchsorted(cuts, middle, side="right")), len(cuts) - 1))
        start += len(group)
    return out


def _collect(names: Sequence[str], groups: list[list[int]], which: list[int], fractions) -> dict[str, list[str]]:
    keys = list(fractions)
    chosen: dict[str, list[int]] = {k: [] for k in keys}
    for group, k in zip(groups, which):
        chosen[keys[k]].extend(group)
    return {k: [names[i] for i in sorted(v)] for k, v in chosen.items()}


def image_wise_split(names: Sequence[str], fractions=(0.7, 0.15, 0.15), seed: int = 0,
                     rotate: float = 0.0) -> dict[str, list[str]]:
    """{split: names}: seeded shuffle, then cut by fractions. Names keep their input order inside a split.

    `rotate` (GG-CNN's --ds-rotate) shifts the start of the shuffled order by that fraction of the data set,
    so that rotate = 0, 0.2, 0.4, ... with fractions (0.8, 0.2) give disjoint validation folds.
    """
    fractions = parse_fractions(fractions)
    order = np.random.default_rng(seed).permutation(len(names))
    order = np.roll(order, -int(round(rotate * len(names))))
    groups = [[int(i)] for i in order]
    return _collect(names, groups, _assign_runs(groups, fractions, len(names)), fractions)


def object_groups(objects: Sequence[Sequence[int] | None]) -> list[list[int]]:
    """Sample indices grouped so that samples sharing an object id are together (union-find); a sample
    without ids (None) is a group of its own. Groups are ordered by their first sample."""
    parent = list(range(len(objects)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owner: dict[int, int] = {}
    for i, ids in enumerate(objects):
        for obj in ids if ids is not None else ():
            j = owner.setdefault(int(obj), i)
            parent[find(i)] = find(j)
    groups: dict[int, list[int]] = {}
    for i in range(len(objects)):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values(), key=lambda g: g[0])


def object_wise_split(names: Sequence[str], fractions=(0.7, 0.15, 0.15), seed: int = 0,
                      objects: Sequence[Sequence[int] | None] | None = None) -> tuple[dict[str, list[str]], str]:
    """({split: names}, grouping) with grouping 'object-ids' or 'sample-order' (see the module docstring).

    objects[i]: the object ids in sample i, or None where unknown.
    """
    fractions = parse_fractions(fractions)
    if objects is not None and len(objects) != len(names):
        raise ValueError(f"objects has {len(objects)} entries for {len(names)} names")
    if objects is None or all(ids is None for ids in objects):
        groups = [[i] for i in range(len(names))]
        return _collect(names, groups, _assign_runs(groups, fractions, len(names)), fractions), "sample-order"
    groups = object_groups(objects)
    if len(groups) == 1 and sum(v > 0 for v in fractions.values()) > 1:
        raise ValueError(f"the object ids join all {len(names)} samples into one group, so no object-wise split "
                         "exists (are the ids numbered per scene rather than per object? use an image-wise split)")
    order = np.random.default_rng(seed).permutation(len(groups))
    groups = [groups[i] for i in order]
    return _collect(names, groups, _assign_runs(groups, fractions, len(names)), fractions), "object-ids"


@dataclasses.dataclass(frozen=True)
class Split:
    """A named partition of a data set's samples, with what produced it."""

    kind: str
    seed: int
    fractions: dict[str, float]
    names: dict[str, list[str]]
    grouping: str | None = None
    dataset: str | None = None
    dataset_path: str | None = None

    def to_json(self) -> dict:
        return {"format": FILE_FORMAT, "version": FILE_VERSION, "kind": self.kind, "grouping": self.grouping,
                "seed": self.seed, "fractions": self.fractions, "dataset": self.dataset,
                "dataset_path": self.dataset_path, "counts": {k: len(v) for k, v in self.names.items()},
                "splits": self.names}

    def save(self, path: str | os.PathLike) -> None:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "w") as f:
            json.dump(self.to_json(), f, indent=1)
            f.write("\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> Split:
        path = os.fspath(path)
        try:
            with open(path) as f:
                data = json.load(f)
        except OSError as e:
            raise DataError(f"{path}: cannot read split file ({e.strerror})") from e
        except json.JSONDecodeError as e:
            raise DataError(f"{path}: not JSON ({e})") from e
        if not isinstance(data, dict) or data.get("format") != FILE_FORMAT:
            raise DataError(f"{path}: not a split file (expected \"format\": \"{FILE_FORMAT}\")")
        missing = [k for k in ("kind", "seed", "fractions", "splits") if k not in data]
        if missing:
            raise DataError(f"{path}: split file lacks {', '.join(missing)}")
        if data["kind"] not in SPLIT_KINDS:
            raise DataError(f"{path}: kind {data['kind']!r}, expected one of {SPLIT_KINDS}")
        return cls(kind=data["kind"], seed=int(data["seed"]),
                   fractions={str(k): float(v) for k, v in data["fractions"].items()},
                   names={str(k): [str(n) for n in v] for k, v in data["splits"].items()},
                   grouping=data.get("grouping"), dataset=data.get("dataset"),
                   dataset_path=data.get("dataset_path"))

    def indices(self, reader, split: str) -> list[int]:
        """Reader indices of the named split's samples (ascending); DataError if a name is not in the reader."""
        if split not in self.names:
            raise KeyError(f"no split {split!r}; this split has {', '.join(self.names)}")
        where = {n: i for i, n in enumerate(reader.names)}
        absent = [n for n in self.names[split] if n not in where]
        if absent:
            raise DataError(f"{getattr(reader, 'root', reader)}: {len(absent)} sample(s) of split {split!r} are not "
                            f"in this data set, e.g. {absent[0]!r} (split made from {self.dataset_path})")
        return sorted(where[n] for n in self.names[split])


def make_split(reader, kind: str = "image", fractions=(0.7, 0.15, 0.15), seed: int = 0,
               dataset: str | None = None, rotate: float = 0.0) -> Split:
    """Split a reader's samples. Object-wise splits read only the label files (no images) for the ids."""
    if kind not in SPLIT_KINDS:
        raise ValueError(f"kind must be one of {SPLIT_KINDS}, got {kind!r}")
    fractions = parse_fractions(fractions)
    names = list(reader.names)
    if kind == "image":
        parts, grouping = image_wise_split(names, fractions, seed, rotate), None
    else:
        if callable(getattr(reader, "split_ids", None)):
            objects = reader.split_ids()
        else:
            objects = []
            for i in range(len(names)):
                ids = reader.load(i, rgb=False, depth=False).object_ids
                objects.append(None if ids is None else [int(v) for v in ids])
        parts, grouping = object_wise_split(names, fractions, seed, objects)
    root = getattr(reader, "root", None)
    return Split(kind=kind, seed=int(seed), fractions=fractions, names=parts, grouping=grouping, dataset=dataset,
                 dataset_path=None if root is None else os.path.abspath(root))
