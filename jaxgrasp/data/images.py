"""Image and depth-TIFF file IO in one place, so every reader reports unreadable files the same way;
also the small drawing helpers that show samples with their rectangles (data inspection).

OpenCV is the image library. Depth TIFFs (Cornell's GG-CNN conversion, Jacquard's LZW-compressed float32)
read with `cv2.imread(path, cv2.IMREAD_UNCHANGED)`; tifffile is only a fallback for TIFF variants OpenCV
rejects and is imported lazily. Depth is written as float32 TIFF with LZW compression (lossless, the same
codec as Jacquard's files), which OpenCV both writes and reads back bit-exactly.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from jaxgrasp.data.sample import DataError

TIFF_LZW = 5  # TIFF compression tag value for LZW (libtiff COMPRESSION_LZW)


def _require_file(path: str, what: str) -> None:
    if not os.path.isfile(path):
        raise DataError(f"{path}: {what} file does not exist")


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB from any image OpenCV reads (grey is expanded, alpha dropped)."""
    path = os.fspath(path)
    _require_file(path, "RGB image")
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: cannot decode the RGB image (corrupt, truncated or not an image file)")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _read_tiff_fallback(path: str) -> np.ndarray | None:
    try:
        import tifffile
    except ImportError:  # pragma: no cover - tifffile is in the dev environment
        return None
    try:
        image = np.asarray(tifffile.imread(path))
    except Exception:  # any decode failure: the caller reports the file
        return None
    return image if image.ndim >= 2 and image.size else None  # a truncated file can give an empty array


def read_depth(path: str | os.PathLike, *, integers: bool = False) -> np.ndarray:
    """(H, W) float32 depth from a float TIFF, as stored (no in-painting here); `integers`: a 16-bit (or
    other integer) TIFF is returned as its raw units too, for a caller that scales them (--depth-scale)."""
    path = os.fspath(path)
    _require_file(path, "depth image")
    depth = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if depth is None:
        depth = _read_tiff_fallback(path)
    if depth is None:
        raise DataError(f"{path}: cannot decode the depth image (corrupt, truncated or not a TIFF file)")
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if depth.ndim != 2:
        raise DataError(f"{path}: expected a single-channel depth image, got shape {depth.shape}")
    if integers and np.issubdtype(depth.dtype, np.integer):
        return depth
    if not np.issubdtype(depth.dtype, np.floating):
        raise DataError(f"{path}: expected float depth in metres, got dtype {depth.dtype}")
    return depth.astype(np.float32, copy=False)


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as PNG (or whatever the suffix says)."""
    path = os.fspath(path)
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"{path}: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if not cv2.imwrite(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: OpenCV could not write the image")


def write_depth(path: str | os.PathLike, depth: np.ndarray) -> None:
    """Write (H, W) depth as float32 LZW-compressed TIFF."""
    path = os.fspath(path)
    depth = np.asarray(depth)
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"{path}: depth must be a 2-D float array, got {depth.shape} {depth.dtype}")
    if not cv2.imwrite(path, np.ascontiguousarray(depth, dtype=np.float32),
                       [cv2.IMWRITE_TIFF_COMPRESSION, TIFF_LZW]):
        raise OSError(f"{path}: OpenCV could not write the TIFF")


OPENING_COLOUR = (255, 40, 40)  # RGB: edges p0->p1 and p2->p3, along the closing direction (opening width)
JAW_COLOUR = (40, 200, 255)  # RGB: edges p1->p2 and p3->p0, where the jaws sit (jaw size)


def depth_to_rgb(depth: np.ndarray) -> np.ndarray:
    """Grey (H, W, 3) uint8 view of a depth image, near = bright, stretched between its 1st/99th percentiles."""
    depth = np.asarray(depth, dtype=np.float32)
    valid = depth[np.isfinite(depth)]
    lo, hi = (np.percentile(valid, [1, 99]) if valid.size else (0.0, 1.0))
    grey = 1.0 - np.clip((np.nan_to_num(depth, nan=hi) - lo) / max(hi - lo, 1e-6), 0, 1)
    return np.repeat((grey * 255).astype(np.uint8)[:, :, None], 3, axis=2)


def draw_rectangles(image: np.ndarray, rectangles: np.ndarray, thickness: int = 1) -> np.ndarray:
    """Copy of an (H, W, 3) uint8 RGB image with each (4, 2) rectangle drawn: opening edges in
    OPENING_COLOUR, jaw edges in JAW_COLOUR."""
    out = np.ascontiguousarray(image, dtype=np.uint8).copy()
    for rect in np.asarray(rectangles, dtype=np.float64).reshape(-1, 4, 2):
        p = [tuple(int(round(v)) for v in corner) for corner in rect]
        for a, b, colour in ((0, 1, OPENING_COLOUR), (2, 3, OPENING_COLOUR), (1, 2, JAW_COLOUR), (3, 0, JAW_COLOUR)):
            cv2.line(out, p[a], p[b], colour, thickness, cv2.LINE_AA)
    return out


def tile_images(images: list[np.ndarray], labels: list[str] | None = None, tile_width: int = 320,
                columns: int = 4) -> np.ndarray:
    """One (H, W, 3) uint8 grid of RGB images, each scaled to tile_width and captioned with its label."""
    if not images:
        raise ValueError("tile_images needs at least one image")
    tiles = []
    for k, image in enumerate(images):
        h, w = image.shape[:2]
        tile = cv2.resize(image, (tile_width, max(1, round(h * tile_width / w))), interpolation=cv2.INTER_AREA)
        if labels is not None:
            cv2.putText(tile, labels[k], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1, cv2.LINE_AA)
        tiles.append(tile)
    height = max(t.shape[0] for t in tiles)
    columns = min(columns, len(tiles))
    rows = -(-len(tiles) // columns)
    grid = np.zeros((rows * height, columns * tile_width, 3), dtype=np.uint8)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, columns)
        grid[r * height: r * height + tile.shape[0], c * tile_width: (c + 1) * tile_width] = tile
    return grid
