"""The frames of one folder and their labels on disk, in the Cornell layout the readers take.

A frame is a `pcdNNNNr.png` (colour) and/or `pcdNNNNd.tiff` (depth, metres) anywhere below the folder, as
`jaxgrasp.capture` or a Cornell copy leaves them. Its labels are `pcdNNNNcpos.txt` (grasps),
`pcdNNNNcneg.txt` (rejected proposals) and `pcdNNNNcpos_ids.txt` (an object id per grasp), and
`pcdNNNNlabel.json` holds the labeller's own state: the save version (so that two tabs cannot overwrite each
other unseen) and whether the frame was skipped. A frame without grasps has no cpos file, so the reader
sees only the labelled frames as samples.

Every label that comes in is checked here (finite numbers, centre inside the image, sizes and counts
bounded) and written atomically (a temporary file, then a rename); the frame names the store answers to are
the ones it found, so no request can name a file outside the folder.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import re
import threading

import numpy as np

from jaxgrasp.atomic import write_atomically
from jaxgrasp.data.cornell import read_object_ids, read_rectangles, write_rectangles
from jaxgrasp.data.sample import DataError
from jaxgrasp.grasp import Grasp, corners

MAX_GRASPS = 200  # a frame's grasps or negatives in one save: far above any real scene, far below a flood
MAX_OBJECT_ID = 99
IMAGE_SUFFIXES = {"colour": "r.png", "depth": "d.tiff"}
_FRAME = re.compile(r"(pcd\d{4,})(r\.png|d\.tiff)")
_MAGIC = {"r.png": (b"\x89PNG\r\n\x1a\n",), "d.tiff": (b"II*\x00", b"MM\x00*")}
GRASP_FIELDS = ("x", "y", "angle", "width", "length")


class LabelError(ValueError):
    """A label that cannot be saved as sent; `status` is the HTTP answer (400 bad, 404 unknown, 409 stale)."""

    def __init__(self, message: str, status: int = 400):
        super().__init__(message)
        self.status = status


def _is_image(path: pathlib.Path, suffix: str) -> bool:
    with open(path, "rb") as f:
        head = f.read(8)
    return any(head.startswith(m) for m in _MAGIC[suffix])


def _grasp_dict(g: Grasp, object_id: int | None = None) -> dict:
    d = {k: getattr(g, k) for k in GRASP_FIELDS}
    if object_id is not None:
        d["object_id"] = int(object_id)
    if g.quality is not None:
        d["quality"] = g.quality
    return d


@dataclasses.dataclass(frozen=True)
class Frame:
    """One frame the store found: its name (`01/pcd0100`, relative to the folder) and its files by role."""

    name: str
    prefix: pathlib.Path
    images: dict  # view ('colour', 'depth') -> path of a real image file
    refused: dict  # file name -> why it is not served (not an image, or it leads outside the folder)

    def path(self, suffix: str) -> pathlib.Path:
        return self.prefix.with_name(self.prefix.name + suffix)


class FrameStore:
    """The frames below `folder` and their labels; `read` and `save` are safe to call from several threads."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = pathlib.Path(folder).resolve()
        if not self.folder.is_dir():
            raise DataError(f"{folder}: no such folder (capture frames into it with python -m train.live --save "
                            f"{folder}, or point at a Cornell-layout copy)")
        self._lock = threading.Lock()
        self.frames: dict[str, Frame] = {}
        found: dict[str, dict] = {}
        for path in sorted(self.folder.rglob("pcd*")):  # rglob does not enter linked folders
            m = _FRAME.fullmatch(path.name)
            if not m:
                continue
            name = path.parent.relative_to(self.folder).joinpath(m.group(1)).as_posix()
            entry = found.setdefault(name, {"prefix": path.parent / m.group(1), "images": {}, "refused": {}})
            view = "colour" if m.group(2) == "r.png" else "depth"
            real = path.resolve()
            if not real.is_relative_to(self.folder):
                entry["refused"][path.name] = f"leads outside {self.folder} (a link to {real})"
            elif not real.is_file() or not _is_image(real, m.group(2)):
                entry["refused"][path.name] = f"not a {'PNG' if view == 'colour' else 'TIFF'} image"
            else:
                entry["images"][view] = real
        for name, entry in found.items():
            self.frames[name] = Frame(name, entry["prefix"], entry["images"], entry["refused"])
        if not self.frames:
            raise DataError(f"{self.folder}: no frames (pcdNNNNr.png or pcdNNNNd.tiff) below this folder")

    def frame(self, name: str) -> Frame:
        try:
            return self.frames[name]
        except KeyError:
            raise LabelError(f"no frame {name!r} in {self.folder}", 404) from None

    # -- reading -------------------------------------------------------------------------------------------
    def read(self, name: str) -> dict:
        """What is on disk for a frame: grasps (with object ids), negatives, version and state."""
        frame = self.frame(name)
        grasps, negatives, ids = [], [], None
        cpos, cneg, id_file = frame.path("cpos.txt"), frame.path("cneg.txt"), frame.path("cpos_ids.txt")
        if cpos.is_file():
            rects, _ = read_rectangles(cpos)
            grasps = [Grasp.from_rectangle(r) for r in rects]
            if id_file.is_file():
                ids = read_object_ids(id_file, len(rects), str(cpos))
        if cneg.is_file():
            negatives = [Grasp.from_rectangle(r) for r in read_rectangles(cneg)[0]]
        meta = self._meta(frame)
        state = "skipped" if meta.get("skipped") else ("labelled" if grasps else "not labelled")
        return {"name": name, "version": int(meta.get("version", 0)), "state": state,
                "grasps": [_grasp_dict(g, 0 if ids is None else ids[k]) for k, g in enumerate(grasps)],
                "negatives": [_grasp_dict(g) for g in negatives]}

    def summary(self) -> list[dict]:
        """Each frame's name, state and counts, in order."""
        out = []
        for name in self.frames:
            try:
                r = self.read(name)
                out.append({"name": name, "state": r["state"], "grasps": len(r["grasps"]),
                            "negatives": len(r["negatives"]), "version": r["version"]})
            except (DataError, LabelError) as exc:  # a hand-edited label file: listed with what is wrong
                out.append({"name": name, "state": "error", "error": str(exc), "grasps": 0, "negatives": 0})
        return out

    def _meta(self, frame: Frame) -> dict:
        path = frame.path("label.json")
        if not path.is_file():
            return {}
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise DataError(f"{path}: not the labeller's JSON ({exc})") from None
        return meta if isinstance(meta, dict) else {}

    def image_size(self, name: str) -> tuple[int, int]:
        """(width, height) of the frame's images, read from the image header."""
        import cv2

        frame = self.frame(name)
        for view in ("colour", "depth"):
            if view in frame.images:
                image = cv2.imread(str(frame.images[view]), cv2.IMREAD_UNCHANGED)
                if image is not None:
                    return int(image.shape[1]), int(image.shape[0])
        raise LabelError(f"frame {name}: no readable image ({', '.join(frame.refused.values()) or 'none found'})",
                         415)

    # -- writing -------------------------------------------------------------------------------------------
    def save(self, name: str, body, size: tuple[int, int]) -> dict:
        """Check a label sent for a frame (`body`: version, skipped, grasps, negatives), write it, return
        what is now on disk. A version other than the one on disk is refused (status 409)."""
        frame = self.frame(name)
        if not isinstance(body, dict):
            raise LabelError("the label must be a JSON object {version, skipped, grasps, negatives}")
        unknown = set(body) - {"version", "skipped", "grasps", "negatives"}
        if unknown:
            raise LabelError(f"unknown fields {sorted(unknown)}: a label has version, skipped, grasps, negatives")
        version = body.get("version")
        if not isinstance(version, int) or isinstance(version, bool) or version < 0:
            raise LabelError(f"version must be the non-negative integer the frame was read at, got {version!r}")
        skipped = body.get("skipped", False)
        if not isinstance(skipped, bool):
            raise LabelError(f"skipped must be true or false, got {skipped!r}")
        grasps = _check_grasps(body.get("grasps", []), "grasps", size, with_ids=True)
        negatives = _check_grasps(body.get("negatives", []), "negatives", size, with_ids=False)
        if skipped and grasps:
            raise LabelError(f"a skipped frame has no grasps: delete its {len(grasps)} grasps first, or un-skip it")
        with self._lock:
            current = int(self._meta(frame).get("version", 0))
            if version != current:
                raise LabelError(f"frame {name} was saved elsewhere (another tab or window) since you loaded it: "
                                 f"it is at version {current}, your change was made on version {version}. Reload "
                                 f"the frame to see what was saved; your change was not saved.", 409)
            self._write(frame, grasps, negatives, skipped, current + 1)
        return self.read(name)

    def _write(self, frame: Frame, grasps, negatives, skipped: bool, version: int) -> None:
        for suffix, items in (("cpos.txt", grasps), ("cneg.txt", negatives)):
            path = frame.path(suffix)
            if items:
                # A grasp sent back as it was read keeps its rectangle to the bit (corners -> grasp -> corners
                # would move it by rounding at every save); a changed or new one gets the corners of its grasp.
                kept = {}
                if path.is_file():
                    for rect in read_rectangles(path)[0]:
                        g = Grasp.from_rectangle(rect)
                        kept[tuple(getattr(g, k) for k in GRASP_FIELDS)] = rect
                rects = np.array([kept.get(key) if key in kept else corners(*key)[0]
                                  for key in (tuple(g[k] for k in GRASP_FIELDS) for g in items)])
                write_atomically(path, lambda p, r=rects: write_rectangles(p, r))
            else:
                path.unlink(missing_ok=True)
        ids = frame.path("cpos_ids.txt")
        if grasps:
            write_atomically(ids, lambda p: p.write_text("".join(f"{g['object_id']}\n" for g in grasps)))
        else:
            ids.unlink(missing_ok=True)
        meta = {"version": version, "skipped": skipped, "written_by": "jaxgrasp.label"}
        write_atomically(frame.path("label.json"), lambda p: p.write_text(json.dumps(meta) + "\n"))


def _check_grasps(items, what: str, size: tuple[int, int], *, with_ids: bool) -> list[dict]:
    """The grasps of a label, checked: a list of at most MAX_GRASPS objects of finite numbers, centres inside
    the image, opening and jaw sizes positive and at most the image's diagonal, object ids 0..MAX_OBJECT_ID."""
    if not isinstance(items, list):
        raise LabelError(f"{what} must be a list, got {type(items).__name__}")
    if len(items) > MAX_GRASPS:
        raise LabelError(f"{what}: {len(items)} of them, at most {MAX_GRASPS} a frame")
    width, height = size
    diagonal = math.hypot(width, height)
    allowed = set(GRASP_FIELDS) | {"quality"} | ({"object_id"} if with_ids else set())
    out = []
    for k, g in enumerate(items):
        where = f"{what}[{k}]"
        if not isinstance(g, dict):
            raise LabelError(f"{where}: must be an object with {', '.join(GRASP_FIELDS)}")
        if set(g) - allowed:
            raise LabelError(f"{where}: unknown fields {sorted(set(g) - allowed)}")
        values = {}
        for f in GRASP_FIELDS:
            v = g.get(f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise LabelError(f"{where}.{f}: must be a finite number, got {v!r}")
            values[f] = float(v)
        if not (0 <= values["x"] < width and 0 <= values["y"] < height):
            raise LabelError(f"{where}: centre ({values['x']:g}, {values['y']:g}) is outside the {width}x{height} "
                             f"image")
        for f in ("width", "length"):
            if not 0 < values[f] <= diagonal:
                raise LabelError(f"{where}.{f}: {values[f]:g} px, expected more than 0 and at most the image's "
                                 f"diagonal ({diagonal:.0f} px)")
        if with_ids:
            oid = g.get("object_id", 0)
            if isinstance(oid, bool) or not isinstance(oid, int) or not 0 <= oid <= MAX_OBJECT_ID:
                raise LabelError(f"{where}.object_id: must be an integer 0..{MAX_OBJECT_ID}, got {oid!r}")
            values["object_id"] = oid
        out.append(values)
    return out
