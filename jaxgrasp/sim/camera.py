"""The simulated depth camera as OpenGL matrices: pinhole intrinsics -> projection, T_base_cam -> view, and
the rendered depth buffer -> z-depth in metres.

numpy only (no pybullet), so the camera model is testable where pybullet is not installed. Conventions are
those of jaxgrasp.robot.camera (OpenCV optical frame: x right, y down, z forward; pixel centres at integers;
z-depth, not ray length). OpenGL's eye frame is the optical frame turned 180 degrees about x (y up, looking
down -z), its pixels are centred at half-integers and its normalised y points up the image, which pybullet
flips so that row 0 is the top row, as in a camera image.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxgrasp.robot.camera import REALSENSE_D435_640X480, CameraIntrinsics
from jaxgrasp.robot.transforms import as_transform, invert, make_transform

# Optical frame -> OpenGL eye frame: x kept, y and z negated.
_GL_FROM_OPTICAL = np.diag([1.0, -1.0, -1.0, 1.0])
# The camera looks straight down: optical x = base +x, y = base -y, z = base -z.
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


# Where pybullet's TinyRenderer samples pixel (column u, row v) in window coordinates (x right from the
# left edge, y down from the top edge, both in pixels): at (u + 0, v + 1). Measured by rendering box edges
# at fractional pixel positions (tests/test_sim.py checks it); OpenGL's own rule would be (u + 0.5, v + 0.5).
TINY_RENDERER_SAMPLE_OFFSET = (0.0, 1.0)


def projection_matrix(K: CameraIntrinsics, width: int, height: int, near: float, far: float,
                      sample_offset: tuple[float, float] = TINY_RENDERER_SAMPLE_OFFSET) -> np.ndarray:
    """4x4 OpenGL projection of pinhole intrinsics K for a width x height image and clip planes near < far
    (metres), such that the renderer samples pixel (u, v) exactly where K projects to (u, v): a rendered
    pixel shows the surface K.deproject puts there (OpenCV's convention, pixel centres at integers)."""
    if not 0 < near < far:
        raise ValueError(f"projection_matrix: need 0 < near < far, got near={near}, far={far}")
    w, h = float(width), float(height)
    ox, oy = sample_offset
    return np.array([
        [2 * K.fx / w, 0.0, 1.0 - 2 * (K.cx + ox) / w, 0.0],
        [0.0, 2 * K.fy / h, 2 * (K.cy + oy) / h - 1.0, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])


def view_matrix(T_base_cam) -> np.ndarray:
    """4x4 OpenGL view matrix (base -> eye frame) of the optical-frame camera pose T_base_cam."""
    return _GL_FROM_OPTICAL @ invert(as_transform(T_base_cam, "T_base_cam"))


def gl_list(M: np.ndarray) -> list[float]:
    """A 4x4 matrix as the 16 column-major floats pybullet's getCameraImage takes."""
    return [float(v) for v in np.asarray(M, dtype=np.float64).T.reshape(16)]


def linearise_depth(buffer, near: float, far: float) -> np.ndarray:
    """z-depth in metres (float32) of an OpenGL depth buffer in [0, 1]; 1 (nothing drawn) reads `far`."""
    d = np.asarray(buffer, dtype=np.float64)
    return (far * near / (far - (far - near) * d)).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class SimCamera:
    """A depth camera looking straight down at the base origin from `height` metres (default: RealSense-D435-
    like 640x480 intrinsics, 0.65 m, near 0.1 m, far 2 m). `T_base_cam` is its pose for jaxgrasp.robot."""

    intrinsics: CameraIntrinsics = REALSENSE_D435_640X480
    height: float = 0.65
    near: float = 0.1
    far: float = 2.0

    def __post_init__(self):
        if self.intrinsics.width is None or self.intrinsics.height is None:
            raise ValueError("SimCamera: intrinsics need width and height (the rendered image size)")
        if not self.near < self.height < self.far:
            raise ValueError(f"SimCamera: the table at {self.height} m must lie between near={self.near} "
                             f"and far={self.far}")

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.intrinsics.height), int(self.intrinsics.width)

    @property
    def T_base_cam(self) -> np.ndarray:
        return make_transform(DOWN, [0.0, 0.0, self.height])

    @property
    def projection(self) -> np.ndarray:
        return projection_matrix(self.intrinsics, self.intrinsics.width, self.intrinsics.height, self.near, self.far)

    @property
    def view(self) -> np.ndarray:
        return view_matrix(self.T_base_cam)

    def pixel_of(self, point_base) -> np.ndarray:
        """(x, y) pixel of a base-frame point."""
        p = invert(self.T_base_cam) @ np.append(np.asarray(point_base, dtype=np.float64), 1.0)
        return self.intrinsics.project(p[:3])

    def metres_per_pixel(self, depth: float | None = None) -> float:
        return float(self.height if depth is None else depth) / self.intrinsics.fx
