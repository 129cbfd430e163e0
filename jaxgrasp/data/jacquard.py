"""The Jacquard data set layout (simulated scenes): reader and grasp-file parser.

Files per view, anywhere below the root: `N_<id>_RGB.png` (1024x1024), `N_<id>_perfect_depth.tiff` and
`N_<id>_stereo_depth.tiff` (float32 metres, LZW-compressed; stereo marks failed matches with -1, which
in-painting fills), `N_<id>_grasps.txt` with one `x;y;theta;w;h` line per grasp.

Grasp lines follow GG-CNN's `load_jacquard_grasps`, which builds `Grasp(center=(y, x), angle=-theta in
radians, length=w, width=h)`: theta is in degrees with the opposite sign to our convention, w is the
opening width (along the closing direction, GG-CNN's "length") and h the jaw size (GG-CNN's "width").
A view without a grasps file is a DataError naming the missing file unless `require_grasps=False`
(then it has 0 rectangles), which is how the depth/RGB loading is tested on the real views we have.
"""

from __future__ import annotations

import glob
import os

import numpy as np

from jaxgrasp.data.depth import inpaint_depth
from jaxgrasp.data.images import read_depth, read_rgb
from jaxgrasp.data.sample import DataError, GraspSample, SampleReader, empty_rectangles, read_label_rows
from jaxgrasp.grasp import corners

DEPTH_KINDS = ("perfect", "stereo")
_SUFFIXES = ("_RGB.png", "_perfect_depth.tiff", "_stereo_depth.tiff", "_grasps.txt")


def read_jacquard_grasps(path: str | os.PathLike) -> np.ndarray:
    """(N, 4, 2) float64 rectangles of a Jacquard `_grasps.txt` file (see the module docstring)."""
    path = os.fspath(path)
    rows = [values for _, _, values in read_label_rows(path, "Jacquard grasp file", fields=5,
                                                       expected="'x;y;theta;w;h'", sep=";")]
    if not rows:
        return empty_rectangles()
    x, y, theta, w, h = np.asarray(rows, dtype=np.float64).T
    return corners(x, y, -np.deg2rad(theta), w, h)


def jacquard_line(grasp) -> str:
    """One `x;y;theta;w;h` line of a Grasp, the inverse of `read_jacquard_grasps`: theta in degrees with the
    Jacquard sign (minus our angle), w the opening width, h the jaw size, two decimals, as GG-CNN's and
    GR-ConvNet's `Grasp.to_jacquard` write it."""
    theta = -np.degrees(grasp.angle) + 0.0  # + 0.0: no '-0.00'
    return f"{grasp.x:.2f};{grasp.y:.2f};{theta:.2f};{grasp.width:.2f};{grasp.length:.2f}"


def write_jacquard_grasps(path: str | os.PathLike, grasps) -> str:
    """Write Grasps as a Jacquard `_grasps.txt`-style file (one `jacquard_line` each); returns the path."""
    path = os.fspath(path)
    with open(path, "w") as f:
        f.writelines(jacquard_line(g) + "\n" for g in grasps)
    return path


class JacquardReader(SampleReader):
    """Random access to Jacquard views; `depth` picks 'perfect' (rendered) or 'stereo' depth. Picklable."""

    def __init__(self, root: str | os.PathLike, *, use_depth: bool = True, use_rgb: bool = True,
                 depth: str = "perfect", require_grasps: bool = True):
        if depth not in DEPTH_KINDS:
            raise ValueError(f"depth must be one of {DEPTH_KINDS}, got {depth!r}")
        self.root = os.fspath(root)
        self.use_depth = use_depth
        self.use_rgb = use_rgb
        self.depth = depth
        self.require_grasps = require_grasps
        if not os.path.isdir(self.root):
            raise DataError(f"{self.root}: Jacquard data folder does not exist")
        prefixes = set()
        for suffix in _SUFFIXES:
            for p in glob.glob(os.path.join(glob.escape(self.root), "**", "*" + suffix), recursive=True):
                prefixes.add(p[: -len(suffix)])
        if not prefixes:
            raise DataError(f"{self.root}: no Jacquard files (*_RGB.png, *_perfect_depth.tiff, *_grasps.txt) "
                            "below this folder")
        self._prefixes = sorted(prefixes, key=lambda p: os.path.relpath(p, self.root))
        self.names = [os.path.relpath(p, self.root).replace(os.sep, "/") for p in self._prefixes]

    def paths(self, i: int) -> dict[str, str]:
        p = self._prefixes[i]
        return {"rgb": p + "_RGB.png", "depth": p + f"_{self.depth}_depth.tiff", "grasps": p + "_grasps.txt"}

    def load(self, i: int, *, rgb: bool | None = None, depth: bool | None = None) -> GraspSample:
        """Sample i; `rgb`/`depth` override use_rgb/use_depth."""
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for {len(self)} samples in {self.root}")
        paths = self.paths(i)
        used = {}
        if os.path.isfile(paths["grasps"]):
            rectangles = read_jacquard_grasps(paths["grasps"])
            used["grasps"] = paths["grasps"]
        elif self.require_grasps:
            raise DataError(f"{paths['grasps']}: grasp file does not exist (pass require_grasps=False to "
                            "load views without labels)")
        else:
            rectangles = empty_rectangles()
        image = None
        if self.use_rgb if rgb is None else rgb:
            image = read_rgb(paths["rgb"])
            used["rgb"] = paths["rgb"]
        depth_image = None
        if self.use_depth if depth is None else depth:
            raw = read_depth(paths["depth"])
            try:
                depth_image = inpaint_depth(raw)
            except ValueError as e:
                raise DataError(f"{paths['depth']}: {e}") from None
            used["depth"] = paths["depth"]
        if image is not None and depth_image is not None and image.shape[:2] != depth_image.shape:
            raise DataError(f"{paths['depth']}: depth is {depth_image.shape}, but {paths['rgb']} is "
                            f"{image.shape[:2]}: expected the same size")
        return GraspSample(name=self.names[i], rectangles=rectangles, rgb=image, depth=depth_image, paths=used)
