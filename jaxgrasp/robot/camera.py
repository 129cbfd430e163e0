"""Pinhole camera: intrinsics, pixel <-> 3D point, and a pixel grasp -> 6-DoF grasp pose in the camera frame.

Frames and conventions
* Camera frame (OpenCV/ROS optical frame): x right, y down, z forward along the optical axis; metres.
* Pixels: (x, y) = (column, row), y pointing down the image, integer values at pixel centres (OpenCV).
* Depth: z-depth in metres (distance along the optical axis, what a RealSense depth frame aligned to the
  colour stream holds after multiplying by its depth scale), not the length of the ray.
* Grasp angle: that of jaxgrasp.grasp.Grasp. The closing direction in the image is
  d = (cos angle, -sin angle) in (x, y) pixels, so angle 0 closes along +x (left-right on screen) and a
  positive angle turns anti-clockwise on screen (the minus sign undoes the downward y axis); the jaws lie
  along n = (sin angle, cos angle). Rectangles from `Grasp.to_rectangle` have p0 -> p1 along d.

Grasp frame (columns of its rotation, all in the camera frame)
* x: closing direction, the image direction d carried into the camera frame: image x -> camera x,
  image y -> camera y, i.e. (cos angle / fx, -sin angle / fy, 0) normalised; (cos angle, -sin angle, 0)
  when fx = fy. The deprojected p0 -> p1 edge of `Grasp.to_rectangle` lies along it.
* y: z cross x, along the jaws ((sin angle, cos angle, 0), the image n direction, when fx = fy).
* z: approach, the camera's +z axis (the gripper moves along the optical axis, whatever the surface normal).
This is right-handed, and is GPD's [approach, binormal, axis] frame with approach = z, binormal = x,
axis = y. A grasp equals its 180-degree twin about the approach axis; the angle is wrapped to
[-pi/2, pi/2), so the x axis never points to the image's left (cos angle >= 0).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (no distortion: undistort first, or use a camera whose driver reports
    none, as RealSense colour streams at default settings do). width/height: the image size, for reference."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self):
        for name in ("fx", "fy", "cx", "cy"):
            v = float(getattr(self, name))
            if not np.isfinite(v):
                raise ValueError(f"CameraIntrinsics: {name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"CameraIntrinsics: focal lengths must be positive pixels, got fx={self.fx}, fy={self.fy}")

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K (as cv2 and ROS camera_info.K use it, row-major)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_matrix(cls, K, width: int | None = None, height: int | None = None) -> CameraIntrinsics:
        """From a 3x3 K (or ROS camera_info.K's 9 numbers); a non-zero skew is an error."""
        K = np.asarray(K, dtype=np.float64).reshape(3, 3)
        if abs(K[0, 1]) > 1e-9 or not np.allclose(K[2], [0, 0, 1]) or abs(K[1, 0]) > 1e-9:
            raise ValueError(f"CameraIntrinsics.from_matrix: expected [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    def warped(self, A, width: int | None = None, height: int | None = None) -> CameraIntrinsics:
        """Intrinsics of an image made by the pixel map p' = A p (3x3, scale and shift only), e.g. the
        network input: `warped(jaxgrasp.data.transforms.sample_matrix(centre, 300, 128), 128, 128)`.
        Grasps detected in that image then deproject with these intrinsics directly."""
        A = np.asarray(A, dtype=np.float64)
        if A.shape != (3, 3) or abs(A[0, 1]) > 1e-9 or abs(A[1, 0]) > 1e-9 or not np.allclose(A[2], [0, 0, 1]):
            raise ValueError("CameraIntrinsics.warped: A must be a 3x3 scale-and-shift pixel map [[sx,0,bx],"
                             f"[0,sy,by],[0,0,1]] (a rotated image has no pinhole K of this form), got {A.tolist()}")
        K = A @ self.matrix
        return CameraIntrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    def deproject(self, x, y, depth) -> np.ndarray:
        """3D points (..., 3) in the camera frame of pixels (x, y) at z-depth `depth` (metres, > 0)."""
        x, y, z = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, depth)))
        _check_depth(z, "CameraIntrinsics.deproject")
        return np.stack([(x - self.cx) * z / self.fx, (y - self.cy) * z / self.fy, z], axis=-1)

    def project(self, points) -> np.ndarray:
        """Pixels (..., 2) as (x, y) of camera-frame points (..., 3) in front of the camera (z > 0)."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise ValueError(f"CameraIntrinsics.project: points must have shape (..., 3), got {p.shape}")
        _check_depth(p[..., 2], "CameraIntrinsics.project (point z)")
        return np.stack([self.fx * p[..., 0] / p[..., 2] + self.cx, self.fy * p[..., 1] / p[..., 2] + self.cy], axis=-1)

    def metres_per_pixel(self, angle, depth) -> np.ndarray:
        """Metres per pixel at z-depth `depth` along the image direction of `angle` (Grasp convention):
        depth * |(cos a / fx, sin a / fy)|; depth / fx for angle 0 (horizontal), depth / fy for +-pi/2."""
        a, z = np.asarray(angle, dtype=np.float64), np.asarray(depth, dtype=np.float64)
        return z * np.hypot(np.cos(a) / self.fx, np.sin(a) / self.fy)


# A typical RealSense D435 colour stream at 640x480 (fx = fy ~ 615 px, principal point near the centre).
# These are NOT calibrated values: read your own unit's from the driver (rs2::video_stream_profile::
# get_intrinsics, or the ROS camera_info topic's K) and pass CameraIntrinsics(...) or from_matrix(K).
REALSENSE_D435_640X480 = CameraIntrinsics(fx=615.0, fy=615.0, cx=320.0, cy=240.0, width=640, height=480)


@dataclasses.dataclass(frozen=True, eq=False)
class CameraGrasp:
    """A grasp in the camera frame: `pose` is T_cam_grasp (4x4; columns closing, jaw, approach; see the
    module docstring), `width` the opening in metres, `quality` the network's score (None if unknown)."""

    pose: np.ndarray
    width: float
    quality: float | None = None


def grasp_rotation(angle: float, intrinsics: CameraIntrinsics | None = None) -> np.ndarray:
    """Rotation of the grasp frame in the camera frame for an image angle (Grasp convention, radians);
    with intrinsics, the closing direction accounts for fx != fy (see the module docstring)."""
    fx, fy = (1.0, 1.0) if intrinsics is None else (intrinsics.fx, intrinsics.fy)
    c, s = np.cos(angle) / fx, -np.sin(angle) / fy
    n = np.hypot(c, s)
    c, s = c / n, s / n
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # columns: closing, jaw = z x closing, approach


def grasp_pose_in_camera(grasp, depth: float, intrinsics: CameraIntrinsics, *,
                         depth_offset: float = 0.0) -> CameraGrasp:
    """6-DoF camera-frame pose of a pixel grasp (anything with x, y, angle, width in pixels and optionally
    quality, e.g. jaxgrasp.grasp.Grasp) whose centre lies at z-depth `depth` metres.

    The grasp point is the deprojected centre moved `depth_offset` metres further along the viewing ray
    (z grows by depth_offset; positive grasps deeper than the measured surface). The opening width in
    metres is width_px * metres_per_pixel(angle, depth): width_px * depth / fx for a horizontal grasp.
    """
    depth = float(depth)
    _check_depth(np.asarray(depth), "grasp_pose_in_camera: depth")
    centre = intrinsics.deproject(grasp.x, grasp.y, depth)
    z = depth + float(depth_offset)
    _check_depth(np.asarray(z), "grasp_pose_in_camera: depth + depth_offset")
    T = np.eye(4)
    T[:3, :3] = grasp_rotation(grasp.angle, intrinsics)
    T[:3, 3] = centre * (z / depth)
    T.flags.writeable = False
    width = float(grasp.width) * float(intrinsics.metres_per_pixel(grasp.angle, depth))
    quality = getattr(grasp, "quality", None)
    return CameraGrasp(T, width, None if quality is None else float(quality))


def depth_at(depth_image, x: float, y: float, radius: int = 2) -> float:
    """Median of the valid (finite, > 0) depths in the (2 radius + 1)^2 window around pixel (x, y):
    single depth pixels are often holes (0 or NaN) or flying pixels at object edges."""
    d = np.asarray(depth_image, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth_at: depth_image must be (H, W), got shape {d.shape}")
    h, w = d.shape
    cx, cy = int(round(float(x))), int(round(float(y)))
    if not (0 <= cx < w and 0 <= cy < h):
        raise ValueError(f"depth_at: pixel ({x}, {y}) lies outside the {w}x{h} depth image")
    win = d[max(cy - radius, 0):cy + radius + 1, max(cx - radius, 0):cx + radius + 1]
    valid = win[np.isfinite(win) & (win > 0)]
    if valid.size == 0:
        raise ValueError(f"depth_at: no valid depth (all 0 or NaN) within {radius} px of ({x}, {y})")
    return float(np.median(valid))


def _check_depth(z: np.ndarray, what: str) -> None:
    if not np.all(np.isfinite(z)) or np.any(z <= 0):
        bad = z[~(np.isfinite(z) & (z > 0))] if z.ndim else z
        raise ValueError(f"{what}: depth must be finite and positive (metres in front of the camera), "
                         f"got {np.ravel(bad)[:3]}")
