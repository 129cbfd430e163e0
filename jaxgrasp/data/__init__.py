"""Grasp data sets: one sample type (`GraspSample`), one random-access reader per on-disk format, and the
registry that `--dataset NAME` looks readers up in.

Readers are light to construct (they only list label files), picklable, and load files in `__getitem__`,
so a grain data source can wrap them directly.
"""

from __future__ import annotations

from jaxgrasp.data.cornell import CornellReader, read_rectangles, write_cornell_sample
from jaxgrasp.data.crops import CornellCropsReader
from jaxgrasp.data.jacquard import JacquardReader
from jaxgrasp.data.sample import DataError, GraspSample

READERS = {
    "cornell": CornellReader,
    "jacquard": JacquardReader,
    "cornell-crops": CornellCropsReader,
}


def open_dataset(name: str, path, **options):
    """The reader registered under `name` ('cornell', 'jacquard', 'cornell-crops') opened on `path`;
    options go to the reader (e.g. use_depth=False, depth='stereo', require_grasps=False)."""
    try:
        reader = READERS[name]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; expected one of {', '.join(sorted(READERS))}") from None
    return reader(path, **options)


__all__ = ["READERS", "open_dataset", "CornellReader", "CornellCropsReader", "JacquardReader", "DataError",
           "GraspSample", "read_rectangles", "write_cornell_sample"]
