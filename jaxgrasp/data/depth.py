"""Depth-image clean-up shared by all readers: hole in-painting and the network-input normalisation.

Both follow GG-CNN (`utils/dataset_processing/image.py`, `DepthImage.inpaint` and `.normalise`) so that
models trained here see the same input as the published ones.
"""

from __future__ import annotations

import cv2
import numpy as np


def depth_holes(depth: np.ndarray) -> np.ndarray:
    """Boolean mask of missing pixels: NaN/inf, zero, and negative values (Jacquard's stereo depth marks
    failed matches with -1; GG-CNN's point-cloud conversion leaves 0 where no point projects)."""
    depth = np.asarray(depth)
    return ~np.isfinite(depth) | (depth <= 0)


def inpaint_depth(depth: np.ndarray) -> np.ndarray:
    """Fill the holes of `depth` (see `depth_holes`) with cv2.inpaint, GG-CNN's way; float32 result.

    GG-CNN's recipe: pad 1 px (reflected border), scale by the largest absolute value so the image lies in
    [-1, 1] (cv2.inpaint only takes 8-bit or float32), in-paint with Navier-Stokes, radius 1, then crop the
    padding and scale back. Valid pixels keep their value (up to float32 rounding of the scaling).
    Raises ValueError when no pixel is valid (nothing to in-paint from).
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    holes = depth_holes(depth)
    if not holes.any():
        return depth.copy()
    if holes.all():
        raise ValueError("depth image has no valid pixel (all NaN, zero or negative): nothing to in-paint from")
    filled = np.where(holes, 0.0, depth).astype(np.float32)
    padded = cv2.copyMakeBorder(filled, 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    mask = cv2.copyMakeBorder(holes.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_DEFAULT)
    scale = float(np.abs(padded).max())
    out = cv2.inpaint(padded / scale, mask, 1, cv2.INPAINT_NS)[1:-1, 1:-1] * scale
    out = out.astype(np.float32)
    out[~holes] = depth[~holes]  # keep valid pixels exactly
    return out


def normalise_depth(depth: np.ndarray) -> np.ndarray:
    """Network input from metres: subtract the image mean, clip to [-1, 1], float32 (GG-CNN's `normalise`).

    The result is relative depth around the mean, so the camera height does not matter; the clip only bites
    for scenes deeper than 1 m around their mean. Holes must be in-painted first (a NaN would poison the mean).
    """
    depth = np.asarray(depth, dtype=np.float32)
    return np.clip(depth - depth.mean(), -1.0, 1.0).astype(np.float32)
