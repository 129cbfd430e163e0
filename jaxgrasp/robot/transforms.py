"""Rigid transforms as 4x4 numpy matrices, quaternions (x, y, z, w) and their JSON form.

Naming: ``T_a_b`` maps points in frame b to frame a (p_a = T_a_b @ p_b), so T_base_end is the end-effector
pose in the base frame and chains read left to right: T_base_grasp = T_base_end @ T_end_cam @ T_cam_grasp.
Quaternions are scalar-last (x, y, z, w), the order of ROS geometry_msgs/Quaternion and of scipy.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# Tolerances for "rigid": orthonormal rotation and a [0, 0, 0, 1] last row. Loose enough for matrices
# printed with 6 decimals, tight enough to catch a scale, a shear or a transposed matrix.
RIGID_ATOL = 1e-4
QUATERNION_NORM_ATOL = 1e-2


def as_transform(T, what: str = "transform") -> np.ndarray:
    """T as a float64 (4, 4) array after checking that it is a rigid transform; errors say what is wrong."""
    M = np.asarray(T, dtype=np.float64)
    if M.shape != (4, 4):
        raise ValueError(f"{what}: expected a 4x4 homogeneous matrix, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{what}: contains NaN or infinite entries")
    if not np.allclose(M[3], [0.0, 0.0, 0.0, 1.0], atol=RIGID_ATOL):
        raise ValueError(f"{what}: last row must be [0, 0, 0, 1], got {M[3].tolist()} (not a rigid transform)")
    R = M[:3, :3]
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > RIGID_ATOL:
        raise ValueError(f"{what}: rotation part is not orthonormal (max |R^T R - I| = {err:.3g}); "
                         "a rigid transform has no scale or shear")
    if np.linalg.det(R) < 0:
        raise ValueError(f"{what}: rotation part has determinant -1 (a reflection, not a rigid transform)")
    return M


def make_transform(R, t) -> np.ndarray:
    """4x4 matrix of rotation R (3, 3) and translation t (3,)."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=np.float64)
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T) -> np.ndarray:
    """Inverse of a rigid transform (R^T, -R^T t), exact where np.linalg.inv would round."""
    T = np.asarray(T, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def matrix_to_quaternion(R) -> np.ndarray:
    """(x, y, z, w) unit quaternion of a rotation matrix, sign chosen so that w >= 0."""
    q = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    return -q if q[3] < 0 else q


def quaternion_to_matrix(q, what: str = "quaternion") -> np.ndarray:
    """Rotation matrix of an (x, y, z, w) quaternion; its norm must be 1 within 1e-2 (then it is normalised)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"{what}: expected 4 finite numbers [x, y, z, w], got {q.tolist()}")
    n = np.linalg.norm(q)
    if abs(n - 1.0) > QUATERNION_NORM_ATOL:
        raise ValueError(f"{what}: norm {n:.4g} is not 1; expected a unit quaternion in [x, y, z, w] order")
    return Rotation.from_quat(q / n).as_matrix()


def rotation_angle(R) -> float:
    """Rotation angle in radians (0..pi) of a 3x3 rotation matrix, stable near 0 and pi."""
    return float(np.linalg.norm(Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_rotvec()))


def transform_error(T_est, T_true) -> tuple[float, float]:
    """(rotation error in degrees, translation error in millimetres) of T_est against T_true (metres)."""
    T_est, T_true = np.asarray(T_est, dtype=np.float64), np.asarray(T_true, dtype=np.float64)
    deg = np.degrees(rotation_angle(T_est[:3, :3] @ T_true[:3, :3].T))
    mm = 1000.0 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
    return float(deg), mm


def pose_from_json(obj, what: str = "pose") -> np.ndarray:
    """4x4 transform from JSON: a 4x4 nested list, or {"position": [x, y, z], "quaternion": [x, y, z, w]}."""
    if isinstance(obj, dict):
        missing = {"position", "quaternion"} - set(obj)
        if missing:
            raise ValueError(f"{what}: a pose object needs 'position' and 'quaternion', missing {sorted(missing)}")
        p = np.asarray(obj["position"], dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"{what}: position must be 3 finite numbers [x, y, z] in metres, got {obj['position']}")
        return make_transform(quaternion_to_matrix(obj["quaternion"], f"{what}.quaternion"), p)
    try:
        M = np.asarray(obj, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: expected a 4x4 list of numbers or a position/quaternion object") from exc
    return as_transform(M, what)


def pose_to_json(T, form: str = "matrix"):
    """JSON form of a 4x4 transform: form 'matrix' (nested list) or 'quaternion' (position + quaternion)."""
    T = np.asarray(T, dtype=np.float64)
    if form == "matrix":
        return T.tolist()
    if form == "quaternion":
        return {"position": T[:3, 3].tolist(), "quaternion": matrix_to_quaternion(T[:3, :3]).tolist()}
    raise ValueError(f"pose_to_json: form must be 'matrix' or 'quaternion', got {form!r}")
