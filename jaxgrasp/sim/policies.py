"""Grasp policies for the simulator: the detector (a checkpoint), an oracle that reads the simulator's
ground truth (the ceiling of this simulator and executor) and a random one (the floor).

A policy sees a `SceneView` (the rendered frame, the ids of the objects on the table, how many attempts in
a row have failed) and proposes one pixel grasp (jaxgrasp.grasp.Grasp in frame pixels) or None. After k
consecutive failures in one scene a policy proposes its (k mod n)-th best candidate, so it does not
repeat a grasp that just failed on an unchanged scene. numpy/OpenCV only: no pybullet here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Protocol

import cv2
import numpy as np

from jaxgrasp.grasp import Grasp
from jaxgrasp.robot.camera import depth_at

MIN_MASK_PIXELS = 30  # an object showing fewer pixels is (nearly) hidden or out of view: not a target


@dataclasses.dataclass(frozen=True)
class SceneView:
    """What a policy is given: depth (H, W) metres, rgb (H, W, 3) uint8, seg (H, W) body ids, the ids of
    the objects on the table, and the number of consecutive failed attempts in this scene. Only the oracle
    and the random policy read seg/objects (ground truth); the detector reads depth (and rgb if trained on it)."""

    depth: np.ndarray
    rgb: np.ndarray
    seg: np.ndarray
    objects: tuple[int, ...]
    failures: int = 0
    workspace: tuple[int, int, int, int] | None = None  # x0, y0, x1, y1 pixels: where objects can lie
    fx: float | None = None  # the camera's focal length in pixels (to size the fingers in the image)


class Policy(Protocol):
    name: str

    def propose(self, view: SceneView, rng: np.random.Generator) -> Grasp | None: ...


def mask_grasp(mask: np.ndarray, jaw_px: float = 24.0) -> Grasp | None:
    """Grasp across the smallest extent of a binary mask: the centre of its minimum-area rectangle
    (cv2.minAreaRect), closing along the rectangle's short side, width = that side in pixels."""
    points = cv2.findNonZero(mask.astype(np.uint8))
    if points is None or len(points) < 3:
        return None
    rect = cv2.minAreaRect(points)
    corners = cv2.boxPoints(rect).astype(np.float64)
    e01, e12 = corners[1] - corners[0], corners[2] - corners[1]
    short = e01 if np.hypot(*e01) <= np.hypot(*e12) else e12
    angle = math.atan2(-short[1], short[0])
    # +1: a mask's extent in pixel centres is one pixel short of its extent in pixel edges.
    return Grasp(rect[0][0], rect[0][1], angle, float(np.hypot(*short)) + 1.0, jaw_px)


@dataclasses.dataclass(frozen=True)
class OraclePolicy:
    """Ground truth: the visible objects ranked by their top (nearest to the camera first; the one most
    likely free to grasp), the grasp of `mask_grasp` on the chosen one."""

    name: str = "oracle"

    def candidates(self, view: SceneView) -> list[Grasp]:
        ranked = []
        for body in view.objects:
            mask = view.seg == body
            if int(mask.sum()) < MIN_MASK_PIXELS:
                continue
            g = mask_grasp(mask)
            if g is not None:
                ranked.append((float(view.depth[mask].min()), int(body), g))
        ranked.sort(key=lambda r: (r[0], r[1]))
        return [g for _, _, g in ranked]

    def propose(self, view: SceneView, rng: np.random.Generator) -> Grasp | None:
        candidates = self.candidates(view)
        return candidates[view.failures % len(candidates)] if candidates else None


@dataclasses.dataclass(frozen=True)
class RandomPolicy:
    """The floor: with probability `on_object` a random pixel of some object's mask, otherwise a random
    pixel of the workspace (table or object); a uniform angle and a uniform opening of `width_px` pixels."""

    name: str = "random"
    on_object: float = 0.5
    width_px: tuple[float, float] = (20.0, 100.0)

    def propose(self, view: SceneView, rng: np.random.Generator) -> Grasp | None:
        h, w = view.seg.shape
        x0, y0, x1, y1 = view.workspace or (0, 0, w, h)
        objects = np.isin(view.seg, np.asarray(view.objects, dtype=np.int64))
        use_object = rng.uniform() < self.on_object and objects.any()
        if use_object:
            ys, xs = np.nonzero(objects)
            i = int(rng.integers(len(xs)))
            x, y = float(xs[i]), float(ys[i])
        else:
            x, y = float(rng.integers(x0, x1)), float(rng.integers(y0, y1))
        return Grasp(x, y, rng.uniform(-math.pi / 2, math.pi / 2), rng.uniform(*self.width_px), 24.0)


@dataclasses.dataclass(frozen=True)
class FingerClearance:
    """Whether the open fingers can descend beside a pixel grasp, read from the depth frame alone (what a
    robot can check before moving): each finger's footprint (its thickness along the closing axis, its width
    along the jaw), placed where the executor opens it (grasp width + `opening_margin`, see
    jaxgrasp.sim.benchmark.grasp_target), must lie at least `clearance` deeper than the surface at the
    grasp centre. A neighbour, or the object itself under a too narrow grasp, fails it. Lengths in metres."""

    opening_margin: float = 0.02
    finger_thickness: float = 0.01
    finger_width: float = 0.024
    clearance: float = 0.01

    def margin(self, depth: np.ndarray, grasp: Grasp, fx: float) -> float:
        """Depth of the shallowest footprint pixel below the grasp-centre surface (m); -inf off the image."""
        d = np.asarray(depth, dtype=np.float64)
        h, w = d.shape
        if not (0 <= grasp.x <= w - 1 and 0 <= grasp.y <= h - 1):
            return -math.inf
        centre = depth_at(d, grasp.x, grasp.y)
        px = fx / centre  # pixels per metre at the grasp's depth
        half_open = (grasp.width / px + self.opening_margin) / 2 * px
        close = np.array([math.cos(grasp.angle), -math.sin(grasp.angle)])  # image x right, y down
        jaw = np.array([-close[1], close[0]])
        across = np.linspace(0.0, self.finger_thickness * px, 4)
        along = np.linspace(-0.5, 0.5, 7) * self.finger_width * px
        shallowest = math.inf
        for side in (-1.0, 1.0):
            pts = (np.array([grasp.x, grasp.y]) + side * (half_open + across)[:, None, None] * close
                   + along[None, :, None] * jaw).reshape(-1, 2)
            cols, rows = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
            if (cols < 0).any() or (cols >= w).any() or (rows < 0).any() or (rows >= h).any():
                return -math.inf
            vals = d[rows, cols]
            vals = vals[np.isfinite(vals) & (vals > 0)]
            if vals.size:
                shallowest = min(shallowest, float(vals.min()))
        return shallowest - centre

    def is_clear(self, depth: np.ndarray, grasp: Grasp, fx: float) -> bool:
        return self.margin(depth, grasp, fx) >= self.clearance


@dataclasses.dataclass(frozen=True)
class DetectorPolicy:
    """A GraspDetector on the rendered frame: of its `max_grasps` best grasps, those whose fingers have room
    (`clearance`, when the view gives the focal length; None: no check) come first, in quality order, then
    the rest; the (k mod n)-th of that list after k failures in a row."""

    detector: object  # jaxgrasp.detect.GraspDetector
    max_grasps: int = 5
    clearance: FingerClearance | None = FingerClearance()
    name: str = "detector"

    def propose(self, view: SceneView, rng: np.random.Generator) -> Grasp | None:
        use_rgb = "rgb" in self.detector.spec.channels
        use_depth = "depth" in self.detector.spec.channels
        grasps = self.detector.detect(depth=view.depth if use_depth else None, rgb=view.rgb if use_rgb else None,
                                      max_grasps=self.max_grasps)
        if self.clearance is not None and view.fx is not None and grasps:
            clear = [self.clearance.is_clear(view.depth, g, view.fx) for g in grasps]
            grasps = [g for g, c in zip(grasps, clear) if c] + [g for g, c in zip(grasps, clear) if not c]
        return grasps[view.failures % len(grasps)] if grasps else None
