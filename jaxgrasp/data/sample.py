"""The one sample type every reader returns, the error every reader raises for a bad file, and the parser of
the readers' label lines."""

from __future__ import annotations

import dataclasses

import numpy as np


class DataError(ValueError):
    """A data file is missing, unreadable or malformed; the message names the file (and line) and what is wrong."""


class SampleReader:
    """What the file readers share: `names` (one per sample, set by the reader) and `reader[i]` as
    `reader.load(i)`, the random access grain's sources want."""

    names: list[str]

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> "GraspSample":
        return self.load(i)


@dataclasses.dataclass(frozen=True)
class GraspSample:
    """One image with its grasp rectangles.

    rectangles: (N, 4, 2) float64 corners (x, y) per rectangle; p0->p1 along the closing direction.
    rgb: (H, W, 3) uint8 in RGB order, or None when not asked for / not in the format.
    depth: (H, W) float32 metres with holes in-painted, or None.
    object_ids: (N,) int64 object id of each rectangle when the data set labels objects, else None.
    negatives: (M, 4, 2) float64 negative rectangles when the data set has them, else None.
    skipped_rectangles: positive rectangles dropped from the label file because a coordinate was NaN.
    paths: the source files by role ('rgb', 'depth', 'grasps', 'negatives', 'object_ids', ...).
    """

    name: str
    rectangles: np.ndarray
    rgb: np.ndarray | None = None
    depth: np.ndarray | None = None
    object_ids: np.ndarray | None = None
    negatives: np.ndarray | None = None
    skipped_rectangles: int = 0
    paths: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int] | None:
        """(H, W) of whichever image is present, None when neither is loaded."""
        for image in (self.rgb, self.depth):
            if image is not None:
                return int(image.shape[0]), int(image.shape[1])
        return None


def empty_rectangles() -> np.ndarray:
    """A (0, 4, 2) float64 array: the rectangles of a sample without grasps."""
    return np.zeros((0, 4, 2), dtype=np.float64)


def read_label_rows(path: str, what: str, *, fields: int, expected: str, sep: str | None = None,
                    convert=float) -> list[tuple[int, str, list]]:
    """(line number, line, values) of every non-blank line of a text label file: `fields` values per line, split at
    `sep` (whitespace by default) and converted with `convert`. Anything else is a DataError naming the
    file and line: `what` names the file when it cannot be read, `expected` the line's fields ("2 numbers
    'x y'"). Every reader's label lines go through here, so they fail alike."""
    try:
        with open(path) as f:
            lines = f.read().splitlines()
    except OSError as e:
        raise DataError(f"{path}: cannot read {what} ({e.strerror})") from e
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not a text file ({e})") from e
    rows = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue  # blank lines (typically trailing) carry nothing
        values = line.strip().split(sep)
        if len(values) != fields:
            raise DataError(f"{path}: line {number}: expected {expected}, got {len(values)} fields: {line!r}")
        try:
            rows.append((number, line, [convert(v) for v in values]))
        except ValueError:
            raise DataError(f"{path}: line {number}: non-numeric field in {line!r} (expected {expected})") from None
    return rows
