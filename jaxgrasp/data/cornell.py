"""The Cornell grasping data set layout: reader, writer, rectangle-file parser and point-cloud conversion.

Layout (any folder depth below the root; samples are found by a recursive glob for `pcd*cpos.txt`, sorted):

- `pcdXXXXr.png`        RGB image (640x480 in the real set).
- `pcdXXXXd.tiff`       float32 depth in metres, the GG-CNN conversion of the point cloud (see below).
- `pcdXXXX.txt`         the point cloud (PCD v0.7 text, fields `x y z rgb index`); used for depth when no
                        tiff exists. `python -m train.cornell_depth ROOT` writes the tiffs once instead.
- `pcdXXXXcpos.txt`     positive rectangles: 4 lines `x y` per rectangle (corners p0..p3, pixel x = column,
                        y = row; p0->p1 along the gripper closing direction). The real files contain
                        rectangles with NaN coordinates: they are dropped and counted (`skipped_rectangles`).
- `pcdXXXXcneg.txt`     optional negative rectangles, same format.
- `pcdXXXXcpos_ids.txt` optional, for multi-object scenes (many objects per image, e.g. the multi-object set
                        of Chu et al. 2018 converted to this layout): one integer per line, the object id of
                        the rectangle at the same position in `cpos.txt` (NaN-dropped rectangles' ids are
                        dropped with them). Its line count must equal the rectangle count of `cpos.txt`.
                        Ids numbered per scene (0..k-1, as the synthetic generator writes) tell a scene's
                        objects apart; only ids that name the same object across scenes allow an
                        object-wise split (`jaxgrasp.data.splits`), which refuses scene-local ones.

Point cloud to depth follows GG-CNN's `DepthImage.from_pcd`: each point's `index` field gives its pixel
(row = index // 640, col = index % 640), its depth is the Euclidean norm sqrt(x^2 + y^2 + z^2) of the
point (distance to the camera, not z) divided by 1000 (the clouds are in millimetres); pixels without a
point are 0 and get in-painted like every other hole.
"""

from __future__ import annotations

import glob
import os
import re

import numpy as np

from jaxgrasp.data.depth import inpaint_depth
from jaxgrasp.data.images import read_depth, read_rgb, write_depth, write_rgb
from jaxgrasp.data.sample import DataError, GraspSample, SampleReader, empty_rectangles, read_label_rows

CORNELL_SHAPE = (480, 640)
PCD_MILLIMETRES_PER_METRE = 1000.0
_PCD_NAME = re.compile(r"pcd\d+\.txt")  # the point cloud, not cpos/cneg/cpos_ids


# --------------------------------------------------------------------------- rectangle files

def _parse_rectangle_file(path: str) -> np.ndarray:
    """All rectangles of a 4-lines-per-rectangle file as (N, 4, 2) float64, NaN ones included."""
    rows = read_label_rows(path, "rectangle file", fields=2, expected="2 numbers 'x y'")
    points, line_numbers = [values for _, _, values in rows], [number for number, _, _ in rows]
    if len(points) % 4:
        start = line_numbers[len(points) - len(points) % 4]
        raise DataError(
            f"{path}: line {start}: incomplete rectangle, {len(points) % 4} of 4 corner lines "
            f"({len(points)} coordinate lines in the file, expected a multiple of 4)")
    if not points:
        return empty_rectangles()
    return np.asarray(points, dtype=np.float64).reshape(-1, 4, 2)


def read_rectangles(path: str | os.PathLike) -> tuple[np.ndarray, int]:
    """Rectangles of a Cornell-format file (cpos/cneg, or multi-object `*_annotations.txt`).

    Returns ((N, 4, 2) float64 finite rectangles, number of rectangles dropped for NaN/inf coordinates).
    Raises DataError naming the file and line for a field that is not a number, a line that is not `x y`,
    or a line count that is not a multiple of 4.
    """
    rectangles = _parse_rectangle_file(os.fspath(path))
    finite = np.isfinite(rectangles).all(axis=(1, 2))
    return rectangles[finite], int((~finite).sum())


def write_rectangles(path: str | os.PathLike, rectangles: np.ndarray) -> None:
    """Write (N, 4, 2) rectangles as 4 lines `x y` each (shortest exact float text, so it round-trips)."""
    rectangles = _as_rectangles(rectangles, os.fspath(path))
    with open(path, "w") as f:
        for x, y in rectangles.reshape(-1, 2):
            f.write(f"{float(x)!r} {float(y)!r}\n")


def read_object_ids(path: str | os.PathLike, count: int, rectangles_path: str) -> np.ndarray:
    """(count,) int64 ids from a `cpos_ids.txt` file; `count` is the rectangle count of `rectangles_path`."""
    path = os.fspath(path)
    rows = read_label_rows(path, "object-id file", fields=1, expected="one integer object id", convert=int)
    ids = [values[0] for _, _, values in rows]
    if len(ids) != count:
        raise DataError(f"{path}: {len(ids)} object ids, but {rectangles_path} has {count} rectangles "
                        "(expected one id per rectangle, in order)")
    return np.asarray(ids, dtype=np.int64)


def _as_rectangles(rectangles, where: str) -> np.ndarray:
    rectangles = np.asarray(rectangles, dtype=np.float64)
    if rectangles.size == 0:
        return empty_rectangles()
    if rectangles.ndim != 3 or rectangles.shape[1:] != (4, 2):
        raise ValueError(f"{where}: rectangles must be (N, 4, 2), got shape {rectangles.shape}")
    return rectangles


# --------------------------------------------------------------------------- point clouds

def read_pcd_depth(path: str | os.PathLike, shape: tuple[int, int] = CORNELL_SHAPE) -> np.ndarray:
    """(H, W) float32 depth in metres from a Cornell PCD text file, holes (no point) left at 0.

    GG-CNN's `DepthImage.from_pcd`: pixel from the `index` field, depth = |(x, y, z)| / 1000.
    """
    path = os.fspath(path)
    try:
        with open(path) as f:
            lines = f.read().splitlines()
    except OSError as e:
        raise DataError(f"{path}: cannot read point cloud ({e.strerror})") from e
    fields, data_start = None, None
    for number, line in enumerate(lines):
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        key = words[0].upper()
        if key == "FIELDS":
            fields = [w.lower() for w in words[1:]]
        elif key == "DATA":
            if len(words) < 2 or words[1].lower() != "ascii":
                raise DataError(f"{path}: line {number + 1}: only 'DATA ascii' point clouds are supported")
            data_start = number + 1
            break
    if data_start is None:
        raise DataError(f"{path}: no 'DATA ascii' line: not a PCD text file")
    if fields is None:
        fields = ["x", "y", "z", "rgb", "index"]  # Cornell's field order, as GG-CNN assumes
    missing = [k for k in ("x", "y", "z", "index") if k not in fields]
    if missing:
        raise DataError(f"{path}: FIELDS lacks {', '.join(missing)} (expected x y z rgb index)")
    columns = [fields.index(k) for k in ("x", "y", "z", "index")]
    body = [(n, text) for n, text in enumerate(lines[data_start:], start=data_start + 1) if text.strip()]
    values = np.empty((len(body), len(fields)), dtype=np.float64)
    for row, (number, line) in enumerate(body):
        words = line.split()
        if len(words) != len(fields):
            raise DataError(f"{path}: line {number}: expected {len(fields)} values ({' '.join(fields)}), "
                            f"got {len(words)}")
        try:
            values[row] = [float(w) for w in words]
        except ValueError:
            raise DataError(f"{path}: line {number}: non-numeric value in {line!r}") from None
    height, width = shape
    depth = np.zeros(shape, dtype=np.float32)
    if not len(body):
        return depth
    xyz, index = values[:, columns[:3]], values[:, columns[3]]
    bad = (index < 0) | (index >= height * width) | (index != np.floor(index))
    if bad.any():
        number, line = body[int(np.argmax(bad))]
        raise DataError(f"{path}: line {number}: index {line.split()[columns[3]]} is not a pixel "
                        f"of a {height}x{width} image")
    index = index.astype(np.int64)
    distance = np.sqrt((xyz ** 2).sum(axis=1)) / PCD_MILLIMETRES_PER_METRE
    ok = np.isfinite(distance)
    depth[index[ok] // width, index[ok] % width] = distance[ok]
    return depth


# --------------------------------------------------------------------------- reader

class CornellReader(SampleReader):
    """Random access to a Cornell-layout folder tree (also the multi-object and synthetic sets).

    Construction only globs the label files; images are read in `__getitem__`. Picklable.
    """

    def __init__(self, root: str | os.PathLike, *, use_depth: bool = True, use_rgb: bool = True):
        self.root = os.fspath(root)
        self.use_depth = use_depth
        self.use_rgb = use_rgb
        if not os.path.isdir(self.root):
            raise DataError(f"{self.root}: Cornell data folder does not exist")
        cpos = sorted(glob.glob(os.path.join(glob.escape(self.root), "**", "pcd*cpos.txt"), recursive=True),
                      key=lambda p: os.path.relpath(p, self.root))
        if not cpos:
            raise DataError(f"{self.root}: no pcd*cpos.txt label files below this folder (not a Cornell layout?)")
        self._prefixes = [p[: -len("cpos.txt")] for p in cpos]
        self.names = [os.path.relpath(p, self.root).replace(os.sep, "/") for p in self._prefixes]

    def paths(self, i: int) -> dict[str, str]:
        """Every file a sample may have, whether it exists or not."""
        p = self._prefixes[i]
        return {"rgb": p + "r.png", "depth": p + "d.tiff", "point_cloud": p + ".txt", "grasps": p + "cpos.txt",
                "negatives": p + "cneg.txt", "object_ids": p + "cpos_ids.txt"}

    def load(self, i: int, *, rgb: bool | None = None, depth: bool | None = None) -> GraspSample:
        """Sample i; `rgb`/`depth` override the reader's use_rgb/use_depth (False: labels only, fast)."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples in {self.root}")
        want_rgb = self.use_rgb if rgb is None else rgb
        want_depth = self.use_depth if depth is None else depth
        paths = self.paths(i)
        used = {"grasps": paths["grasps"]}

        all_rects = _parse_rectangle_file(paths["grasps"])
        finite = np.isfinite(all_rects).all(axis=(1, 2))
        rectangles = all_rects[finite]
        object_ids = None
        if os.path.isfile(paths["object_ids"]):
            object_ids = read_object_ids(paths["object_ids"], len(all_rects), paths["grasps"])[finite]
            used["object_ids"] = paths["object_ids"]
        negatives = None
        if os.path.isfile(paths["negatives"]):
            negatives, _ = read_rectangles(paths["negatives"])
            used["negatives"] = paths["negatives"]

        rgb_image = None
        if want_rgb:
            rgb_image = read_rgb(paths["rgb"])
            used["rgb"] = paths["rgb"]
        depth_image = None
        if want_depth:
            depth_image, used["depth"] = self._load_depth(paths)
        if rgb_image is not None and depth_image is not None and rgb_image.shape[:2] != depth_image.shape:
            raise DataError(f"{used['depth']}: depth is {depth_image.shape}, but {used['rgb']} is "
                            f"{rgb_image.shape[:2]}: expected the same size")
        return GraspSample(name=self.names[i], rectangles=rectangles, rgb=rgb_image, depth=depth_image,
                           object_ids=object_ids, negatives=negatives,
                           skipped_rectangles=int((~finite).sum()), paths=used)

    @staticmethod
    def _load_depth(paths: dict[str, str]) -> tuple[np.ndarray, str]:
        if os.path.isfile(paths["depth"]):
            source, raw = paths["depth"], read_depth(paths["depth"])
        elif os.path.isfile(paths["point_cloud"]):
            source, raw = paths["point_cloud"], read_pcd_depth(paths["point_cloud"])
        else:
            raise DataError(f"{paths['depth']}: depth asked for, but neither this file nor the point cloud "
                            f"{paths['point_cloud']} exists (pass use_depth=False for RGB only)")
        try:
            return inpaint_depth(raw), source
        except ValueError as e:
            raise DataError(f"{source}: {e}") from None


# --------------------------------------------------------------------------- writer

def write_cornell_sample(folder: str | os.PathLike, index: int, *, rgb: np.ndarray | None,
                         depth: np.ndarray | None, rectangles: np.ndarray, negatives: np.ndarray | None = None,
                         object_ids: np.ndarray | None = None) -> dict[str, str]:
    """Write one sample in the Cornell layout; returns the written paths by role.

    Files: pcd{index:04d}r.png (rgb, (H, W, 3) uint8 RGB), pcd{index:04d}d.tiff (depth, (H, W) float32
    metres, LZW TIFF), pcd{index:04d}cpos.txt, and cneg.txt / cpos_ids.txt when negatives / object_ids are
    given. rgb or depth may be None to skip that file. CornellReader reads the result back.
    """
    folder = os.fspath(folder)
    if int(index) != index or index < 0:
        raise ValueError(f"index must be a non-negative integer, got {index!r}")
    os.makedirs(folder, exist_ok=True)
    prefix = os.path.join(folder, f"pcd{int(index):04d}")
    rectangles = _as_rectangles(rectangles, prefix + "cpos.txt")
    if object_ids is not None:
        object_ids = np.asarray(object_ids)
        if object_ids.shape != (len(rectangles),) or not np.issubdtype(object_ids.dtype, np.integer):
            raise ValueError(f"{prefix}cpos_ids.txt: object_ids must be ({len(rectangles)},) integers, "
                             f"got {object_ids.shape} {object_ids.dtype}")
    if rgb is not None and depth is not None and np.shape(rgb)[:2] != np.shape(depth):
        raise ValueError(f"{prefix}: rgb {np.shape(rgb)} and depth {np.shape(depth)} differ in size")
    written = {}
    if rgb is not None:
        write_rgb(prefix + "r.png", rgb)
        written["rgb"] = prefix + "r.png"
    if depth is not None:
        write_depth(prefix + "d.tiff", depth)
        written["depth"] = prefix + "d.tiff"
    write_rectangles(prefix + "cpos.txt", rectangles)
    written["grasps"] = prefix + "cpos.txt"
    if negatives is not None:
        write_rectangles(prefix + "cneg.txt", negatives)
        written["negatives"] = prefix + "cneg.txt"
    if object_ids is not None:
        with open(prefix + "cpos_ids.txt", "w") as f:
            f.writelines(f"{int(v)}\n" for v in object_ids)
        written["object_ids"] = prefix + "cpos_ids.txt"
    return written


def write_depth_from_point_clouds(root: str | os.PathLike, *, overwrite: bool = False,
                                  shape: tuple[int, int] = CORNELL_SHAPE) -> tuple[list[str], list[str]]:
    """For each `pcdXXXX.txt` below root without a `pcdXXXXd.tiff`, write the tiff (depth in metres, holes
    in-painted), as GG-CNN's `generate_cornell_depth.py` does. Returns (written, skipped-as-existing) paths."""
    root = os.fspath(root)
    if not os.path.isdir(root):
        raise DataError(f"{root}: Cornell data folder does not exist")
    clouds = sorted(p for p in glob.glob(os.path.join(glob.escape(root), "**", "pcd*.txt"), recursive=True)
                    if _PCD_NAME.fullmatch(os.path.basename(p)))
    written, existing = [], []
    for cloud in clouds:
        tiff = cloud[: -len(".txt")] + "d.tiff"
        if os.path.exists(tiff) and not overwrite:
            existing.append(tiff)
            continue
        try:
            depth = inpaint_depth(read_pcd_depth(cloud, shape))
        except ValueError as e:
            if isinstance(e, DataError):
                raise
            raise DataError(f"{cloud}: {e}") from None
        write_depth(tiff, depth)
        written.append(tiff)
    return written, existing
