"""How far a top-1 figure could move with another draw of test images: a bootstrap over groups of images.

The crops of one photograph, or the views of one object, tend to pass or fail together. Resampling single
images would treat them as independent trials and give an interval that is too narrow. So whole groups are
resampled (the cluster bootstrap). The groups are the ones an object-wise split keeps together
(`jaxgrasp.data.splits.object_groups`): images that share an object id (for the crop set, the photograph's
number). An image without ids is a group of its own.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from jaxgrasp.data.splits import object_groups

LEVEL = 0.95
DRAWS = 2000


def record_groups(records: Sequence[dict]) -> tuple[np.ndarray, str]:
    """(a group number per evaluation record, the unit in words). Records carry their rectangles' object ids
    under 'objects' (`jaxgrasp.training.evaluate.score_objects`). When the ids join every image into one group
    (ids numbered per scene, not per object), each image is its own group again."""
    ids = [r["objects"]["ids"] if "objects" in r else None for r in records]
    groups = object_groups(ids)
    if (len(groups) == 1 and len(records) > 1) or all(v is None for v in ids):
        return np.arange(len(records)), "images"
    labels = np.empty(len(records), np.int64)
    for g, members in enumerate(groups):
        labels[members] = g
    return labels, "groups of images sharing an object id"


def bootstrap_interval(correct: Sequence[bool], groups: Sequence[int], *, level: float = LEVEL,
                       draws: int = DRAWS, seed: int = 0) -> tuple[float, float]:
    """The `level` percentile interval of the fraction correct when the groups are drawn again with
    replacement (each draw: as many groups as there are; its fraction: its correct images over its images)."""
    correct, groups = np.asarray(correct, np.float64), np.asarray(groups)
    if correct.shape != groups.shape or correct.ndim != 1 or not len(correct):
        raise ValueError(f"need one group per outcome, got {correct.shape} outcomes and {groups.shape} groups")
    _, inverse = np.unique(groups, return_inverse=True)
    hits, sizes = np.bincount(inverse, weights=correct), np.bincount(inverse).astype(np.float64)
    rng = np.random.default_rng(seed)
    fractions = []
    for start in range(0, draws, 256):  # in chunks: draws x groups indices at once can be large
        pick = rng.integers(0, len(sizes), size=(min(256, draws - start), len(sizes)))
        fractions.append(hits[pick].sum(axis=1) / sizes[pick].sum(axis=1))
    tail = (1.0 - level) / 2.0
    low, high = np.quantile(np.concatenate(fractions), [tail, 1.0 - tail])
    return float(low), float(high)


def accuracy_interval(records: Sequence[dict], key: str = "top1", **kwargs) -> dict:
    """{'val_accuracy_interval': [low, high], 'val_interval_groups': n, 'val_interval_unit': words} of the
    records' `key` outcomes, for a report beside `val_accuracy`."""
    groups, unit = record_groups(records)
    low, high = bootstrap_interval([bool(r[key]) for r in records], groups, **kwargs)
    return {"val_accuracy_interval": [low, high], "val_interval_groups": int(len(np.unique(groups))),
            "val_interval_unit": unit}
