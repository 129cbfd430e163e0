"""The augmented Cornell crops of Chu et al. 2018 (`Images/*.png`, `Annotations/*.txt`): reader and parser.

Annotation lines are `cls xmin ymin xmax ymax`: the box centre is the grasp centre, xmax - xmin the opening
width, ymax - ymin the jaw size, and cls in 1..19 the orientation, theta_deg = (cls - 1) * 10 - 90, the angle
of the closing direction (positive anti-clockwise on screen, image y down). The box is an axis-aligned
stand-in for the rotated rectangle, which we rebuild from those numbers. An empty annotation file is a sample
without grasps (the real set has some). The format has no depth: asking for depth is a DataError.

The crops of one source photograph (`pcdXXXXr_preprocessed_N`: the same `pcdXXXX`) are rotated and shifted
views of one picture. Their rectangles carry the photograph's number XXXX as object id, and `split_ids`
gives it for every crop (labels or not), so an object-wise split keeps each photograph's views together: an
image-wise split would validate on rotated copies of training images.
"""

from __future__ import annotations

import glob
import os
import re

import numpy as np

from jaxgrasp.data.images import read_rgb
from jaxgrasp.data.sample import DataError, GraspSample, SampleReader, read_label_rows
from jaxgrasp.grasp import corners

CROP_CLASSES = 19  # cls 1..19 <-> -90..+90 degrees in 10-degree steps
_SOURCE = re.compile(r"pcd(\d+)")


def source_id(name: str) -> int | None:
    """The source photograph's number of a crop name (`pcd0100r_preprocessed_3` -> 100), None without one."""
    match = _SOURCE.match(name)
    return None if match is None else int(match.group(1))


def class_to_crop_angle(cls) -> np.ndarray:
    """Radians of the crop annotations' orientation class: (cls - 1) * 10 - 90 degrees."""
    return np.deg2rad((np.asarray(cls, dtype=np.float64) - 1) * 10.0 - 90.0)


def read_crop_annotations(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """((N, 4, 2) float64 rectangles, (N,) int64 orientation classes 1..19) of one annotation file.

    Raises DataError naming the file and line for a line that is not 5 numbers, a class outside 1..19,
    or a box with xmax < xmin or ymax < ymin.
    """
    path = os.fspath(path)
    rows, classes = [], []
    for number, line, values in read_label_rows(path, "crop annotation file", fields=5,
                                                expected="'cls xmin ymin xmax ymax'"):
        fields = line.split()
        cls, xmin, ymin, xmax, ymax = values
        if cls != int(cls) or not 1 <= cls <= CROP_CLASSES:
            raise DataError(f"{path}: line {number}: orientation class {fields[0]!r} is not an integer in "
                            f"1..{CROP_CLASSES}")
        if not np.isfinite(values).all() or xmax < xmin or ymax < ymin:
            raise DataError(f"{path}: line {number}: box {fields[1:]} is not xmin ymin xmax ymax with "
                            "xmin <= xmax, ymin <= ymax")
        rows.append((xmin, ymin, xmax, ymax))
        classes.append(int(cls))
    classes = np.asarray(classes, dtype=np.int64)
    if not rows:
        return np.zeros((0, 4, 2), dtype=np.float64), classes
    xmin, ymin, xmax, ymax = np.asarray(rows, dtype=np.float64).T
    rectangles = corners((xmin + xmax) / 2, (ymin + ymax) / 2, class_to_crop_angle(classes),
                                   xmax - xmin, ymax - ymin)
    return rectangles, classes


class CornellCropsReader(SampleReader):
    """Random access to a crop set: one sample per `Annotations/<name>.txt`, image `Images/<name>.png`.

    RGB only (use_depth=True makes every sample a DataError). Picklable; files are read in `__getitem__`.
    `frame_scale`: camera-frame pixels per crop pixel (a crop is a 320 px window of the 640x480 photograph
    resized to 224), so that a model trained on crops records the frame crop a camera image needs.
    """

    frame_scale = 320 / 224

    def __init__(self, root: str | os.PathLike, *, use_rgb: bool = True, use_depth: bool = False):
        self.root = os.fspath(root)
        self.use_rgb = use_rgb
        self.use_depth = use_depth
        annotations = os.path.join(self.root, "Annotations")
        if not os.path.isdir(annotations):
            raise DataError(f"{annotations}: folder does not exist (expected <root>/Images and "
                            "<root>/Annotations of the Chu et al. crop format)")
        files = sorted(glob.glob(os.path.join(glob.escape(annotations), "*.txt")))
        if not files:
            raise DataError(f"{annotations}: no *.txt annotation files")
        self.names = [os.path.basename(p)[: -len(".txt")] for p in files]

    def paths(self, i: int) -> dict[str, str]:
        name = self.names[i]
        return {"rgb": os.path.join(self.root, "Images", name + ".png"),
                "grasps": os.path.join(self.root, "Annotations", name + ".txt")}

    def split_ids(self) -> list[list[int] | None]:
        """Per crop, the object ids an object-wise split groups by: [its source photograph's number]."""
        return [None if (sid := source_id(name)) is None else [sid] for name in self.names]

    def load(self, i: int, *, rgb: bool | None = None, depth: bool | None = None) -> GraspSample:
        """Sample i; `rgb`/`depth` override use_rgb/use_depth."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples in {self.root}")
        paths = self.paths(i)
        if self.use_depth if depth is None else depth:
            raise DataError(f"{paths['rgb']}: depth asked for, but the crop format (Chu et al. 2018) has RGB "
                            "images only; pass use_depth=False")
        rectangles, _ = read_crop_annotations(paths["grasps"])
        used = {"grasps": paths["grasps"]}
        image = None
        if self.use_rgb if rgb is None else rgb:
            image = read_rgb(paths["rgb"])
            used["rgb"] = paths["rgb"]
        sid = source_id(self.names[i])
        ids = None if sid is None else np.full(len(rectangles), sid, dtype=np.int64)
        return GraspSample(name=self.names[i], rectangles=rectangles, rgb=image, object_ids=ids, paths=used)
