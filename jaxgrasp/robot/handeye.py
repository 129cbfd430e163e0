"""Hand-eye calibration, both mounts: the camera's pose on the end effector (eye-in-hand) or in the robot
base frame (eye-to-hand) from robot and marker poses.

The marker (a ChArUco/AprilTag board) is fixed in the base frame and the camera rides on the end effector,
so for every pose i, T_base_marker = E_i X M_i with E_i = T_base_end_i, M_i = T_cam_marker_i and the
unknown X = T_end_cam. Two poses i, j eliminate the marker: A X = X B with
A = E_j^-1 E_i (end-effector motion) and B = M_j M_i^-1 (camera motion), the pairing cv2.calibrateHandEye uses.

Rotation (Park and Martin, "Robot sensor calibration: solving AX = XB on the Euclidean group", 1994):
R_A = R_X R_B R_X^T gives alpha = R_X beta for the rotation vectors alpha = log R_A, beta = log R_B;
the least-squares R_X is (M^T M)^(-1/2) M^T with M = sum beta alpha^T, computed as V U^T from the SVD
M = U S V^T (with a determinant fix, Kabsch's, should noise make it a reflection).
Translation (the paper's second step): (R_A - I) t_X = R_X t_B - t_A stacked over all pairs, solved in
linear least squares through QR (numpy.linalg.qr, then a triangular solve of R t = Q^T d).

Pairs: all (i, j) with i < j by default. Each relative motion then appears, including the large rotations
between poses far apart in the recording, which condition the translation best (its error scales like
1 / sin(angle / 2) of the rotations used); the result does not depend on the order the poses were
recorded in; and it is the pairing of cv2.calibrateHandEye, so the two compare like for like.
The pairs are not independent measurements (each pose appears in N - 1 of them); 'consecutive' uses only
(i, i + 1), N - 1 independent-noise pairs, and is there for comparison. N(N-1)/2 pairs cost nothing for N < 100.

Eye-to-hand (setup='eye-to-hand': the camera is fixed over the table, the board rides on the gripper):
T_base_end_i T_end_board = T_base_cam M_i, so T_end_base_i T_base_cam M_i = T_end_board for every pose:
the eye-in-hand equation with the robot poses inverted (base -> end instead of end -> base) and
X = T_base_cam. The same solver then runs unchanged (this is also how cv2.calibrateHandEye is used for
eye-to-hand); A = E_j E_i^-1 are then the end effector's motions seen in the base frame.
`opencv_robot_world_hand_eye` is the independent reference: cv2.calibrateRobotWorldHandEye solves
A X = Z B for the mount and the board's pose at once (Shah 2013 or Li 2010), without pairing poses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.linalg import solve_triangular
from scipy.spatial.transform import Rotation

from jaxgrasp.robot.transforms import as_transform, invert, make_transform

PAIRINGS = ("all", "consecutive")
SETUPS = ("eye-in-hand", "eye-to-hand")
MIN_POSES = 3
# A pair whose end effector turns less than this carries no usable rotation axis.
MIN_PAIR_ROTATION_DEG = 1.0
# Relative rotation axes all within this angle of one axis: translation along it cannot be found.
MIN_AXIS_SPREAD_DEG = 2.0


class HandEyeError(ValueError):
    """Hand-eye input that cannot give a calibration; the message says why and what to record instead."""


def calibrate_hand_eye(end_poses: Sequence, marker_poses: Sequence, *, pairs: str = "all",
                       setup: str = "eye-in-hand") -> np.ndarray:
    """T_end_cam (4x4) from end-effector poses T_base_end_i and marker poses T_cam_marker_i (4x4, metres);
    with setup='eye-to-hand', T_base_cam from the same inputs (the board on the gripper; module docstring).

    Raises HandEyeError for fewer than 3 poses, lists of different lengths, matrices that are not 4x4
    rigid transforms, and motions that cannot determine X (no rotation, or all rotations about one axis).
    """
    E, M = _check_poses(end_poses, marker_poses)
    E = _solver_end_poses(E, setup)
    A, B, index = relative_motions(E, M, pairs)
    _check_rotation_axes(A, index, "end-effector frame" if setup == "eye-in-hand" else "robot base frame")
    alpha = Rotation.from_matrix(A[:, :3, :3]).as_rotvec()
    beta = Rotation.from_matrix(B[:, :3, :3]).as_rotvec()
    Mx = beta.T @ alpha  # sum over pairs of beta alpha^T
    U, _, Vt = np.linalg.svd(Mx)
    V = Vt.T
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(V @ U.T))])
    R = V @ fix @ U.T
    C = (A[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    d = (np.einsum("ij,kj->ki", R, B[:, :3, 3]) - A[:, :3, 3]).reshape(-1)
    Q, Rq = np.linalg.qr(C)  # reduced: Q (3K, 3), Rq (3, 3) upper triangular
    t = solve_triangular(Rq, Q.T @ d, lower=False)
    return make_transform(R, t)


def relative_motions(end_poses, marker_poses, pairs: str = "all"):
    """(A, B, index): the motions A_k = E_j^-1 E_i and B_k = M_j M_i^-1 (K, 4, 4) of pose pairs index[k] = (i, j)."""
    if pairs not in PAIRINGS:
        raise HandEyeError(f"pairs={pairs!r}: expected one of {PAIRINGS}")
    E, M = np.asarray(end_poses, dtype=np.float64), np.asarray(marker_poses, dtype=np.float64)
    n = len(E)
    if pairs == "all":
        index = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64)
    else:
        index = np.array([(i, i + 1) for i in range(n - 1)], dtype=np.int64)
    E_inv = np.stack([invert(e) for e in E])
    M_inv = np.stack([invert(m) for m in M])
    A = E_inv[index[:, 1]] @ E[index[:, 0]]
    B = M[index[:, 1]] @ M_inv[index[:, 0]]
    return A, B, index


@dataclasses.dataclass(frozen=True, eq=False)
class HandEyeResiduals:
    """Per pair (i, j): how far A X is from X B, as a rotation angle (degrees) and a translation (mm).

    With perfect data both are 0; they grow with pose noise and with a wrong X. A pair far above the rest
    points at a bad marker detection in one of its poses (see `worst_poses`)."""

    pairs: np.ndarray  # (K, 2) pose indices
    rotation_deg: np.ndarray  # (K,)
    translation_mm: np.ndarray  # (K,)

    def summary(self) -> dict:
        r, t = self.rotation_deg, self.translation_mm
        return {"pairs": int(len(r)),
                "rotation_deg": {"rms": _rms(r), "mean": float(r.mean()), "max": float(r.max())},
                "translation_mm": {"rms": _rms(t), "mean": float(t.mean()), "max": float(t.max())}}

    def worst_poses(self, k: int = 3) -> list[tuple[int, float]]:
        """The k poses with the largest mean translation residual over the pairs they appear in (mm)."""
        n = int(self.pairs.max()) + 1
        total, count = np.zeros(n), np.zeros(n)
        for (i, j), t in zip(self.pairs, self.translation_mm):
            total[[i, j]] += t
            count[[i, j]] += 1
        mean = np.where(count > 0, total / np.maximum(count, 1), 0.0)
        order = np.argsort(-mean)[:k]
        return [(int(i), float(mean[i])) for i in order]

    def table(self, limit: int = 10) -> str:
        """Text table of the `limit` pairs with the largest translation residual, then the summary."""
        order = np.argsort(-self.translation_mm)[:limit]
        lines = ["pair (i, j)   rotation deg   translation mm"]
        lines += [f"({i:3d}, {j:3d})   {self.rotation_deg[k]:12.4f}   {self.translation_mm[k]:14.3f}"
                  for k, (i, j) in ((k, self.pairs[k]) for k in order)]
        s = self.summary()
        r, t = s["rotation_deg"], s["translation_mm"]
        lines.append(f"{s['pairs']} pairs: rotation rms {r['rms']:.4f} max {r['max']:.4f} deg, "
                     f"translation rms {t['rms']:.3f} max {t['max']:.3f} mm")
        return "\n".join(lines)


def hand_eye_residuals(end_poses, marker_poses, T_end_cam, *, pairs: str = "all",
                       setup: str = "eye-in-hand") -> HandEyeResiduals:
    """Residuals of A X vs X B for every pair used by `calibrate_hand_eye` with the same `pairs` and `setup`
    (X: T_end_cam, or T_base_cam for eye-to-hand)."""
    E, M = _check_poses(end_poses, marker_poses)
    E = _solver_end_poses(E, setup)
    X = as_transform(T_end_cam, "T_end_cam" if setup == "eye-in-hand" else "T_base_cam")
    A, B, index = relative_motions(E, M, pairs)
    AX, XB = A @ X, X @ B
    dR = np.einsum("kij,klj->kil", AX[:, :3, :3], XB[:, :3, :3])  # AX_R XB_R^T
    rot = np.degrees(np.linalg.norm(Rotation.from_matrix(dR).as_rotvec(), axis=1))
    trans = 1000.0 * np.linalg.norm(AX[:, :3, 3] - XB[:, :3, 3], axis=1)
    return HandEyeResiduals(index, rot, trans)


def _check_poses(end_poses, marker_poses) -> tuple[np.ndarray, np.ndarray]:
    for name, poses in (("end_poses", end_poses), ("marker_poses", marker_poses)):
        if isinstance(poses, np.ndarray) and poses.ndim == 2:
            raise HandEyeError(f"{name}: expected a list of 4x4 matrices, got one array of shape {poses.shape}")
    if len(end_poses) != len(marker_poses):
        raise HandEyeError(f"end_poses has {len(end_poses)} poses but marker_poses has {len(marker_poses)}: "
                           "each end-effector pose needs the marker pose seen from it")
    if len(end_poses) < MIN_POSES:
        raise HandEyeError(f"hand-eye calibration needs at least {MIN_POSES} poses (2 motions about different "
                           f"axes), got {len(end_poses)}; record 10-20 for a usable result")
    E = np.stack([as_transform(T, f"end_poses[{i}]") for i, T in enumerate(end_poses)])
    M = np.stack([as_transform(T, f"marker_poses[{i}]") for i, T in enumerate(marker_poses)])
    return E, M


def _solver_end_poses(E: np.ndarray, setup: str) -> np.ndarray:
    """The poses AX = XB is solved with: T_base_end (eye-in-hand) or their inverses T_end_base (eye-to-hand)."""
    if setup not in SETUPS:
        raise HandEyeError(f"setup={setup!r}: expected one of {SETUPS}")
    return E if setup == "eye-in-hand" else np.stack([invert(e) for e in E])


def _check_rotation_axes(A: np.ndarray, index: np.ndarray, frame: str = "end-effector frame") -> None:
    """Refuse end-effector motions whose rotations cannot fix X: none, or all about parallel axes."""
    rotvec = Rotation.from_matrix(A[:, :3, :3]).as_rotvec()
    angle = np.degrees(np.linalg.norm(rotvec, axis=1))
    turning = angle >= MIN_PAIR_ROTATION_DEG
    if not turning.any():
        raise HandEyeError(f"the end effector barely rotates between poses (largest relative rotation "
                           f"{angle.max():.3f} deg): pure translations cannot determine the camera's rotation; "
                           "tilt the end effector by 10-30 deg about different axes between poses")
    axes = rotvec[turning] / np.radians(angle[turning])[:, None]
    _, v = np.linalg.eigh(axes.T @ axes)
    main = v[:, -1]
    spread = np.degrees(np.arccos(np.clip(np.abs(axes @ main), 0.0, 1.0))).max()
    if spread < MIN_AXIS_SPREAD_DEG:
        raise HandEyeError(
            f"all relative rotations of the end effector are about one axis (every axis within {spread:.2f} deg "
            f"of {np.round(main, 3).tolist()} in the {frame}; need > {MIN_AXIS_SPREAD_DEG} deg): "
            "the camera's offset along that axis cannot be found (AX = XB has a one-parameter family of "
            "solutions); rotate the end effector about at least two non-parallel axes")


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


OPENCV_METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


def opencv_hand_eye(end_poses, marker_poses, method: str = "park", *, setup: str = "eye-in-hand") -> np.ndarray:
    """T_end_cam from cv2.calibrateHandEye, for comparison: R/t_gripper2base = end poses T_base_end,
    R/t_target2cam = marker poses T_cam_marker; it returns R/t_cam2gripper = T_end_cam. Eye-to-hand: the
    end poses inverted (OpenCV's recipe), and it returns T_base_cam."""
    import cv2

    if method not in OPENCV_METHODS:
        raise ValueError(f"opencv_hand_eye: method must be one of {OPENCV_METHODS}, got {method!r}")
    flag = getattr(cv2, f"CALIB_HAND_EYE_{method.upper()}")
    E, M = _check_poses(end_poses, marker_poses)
    E = _solver_end_poses(E, setup)
    R, t = cv2.calibrateHandEye([e[:3, :3] for e in E], [e[:3, 3] for e in E],
                                [m[:3, :3] for m in M], [m[:3, 3] for m in M], method=flag)
    return make_transform(R, t.reshape(3))


OPENCV_ROBOT_WORLD_METHODS = ("shah", "li")


def opencv_robot_world_hand_eye(end_poses, marker_poses, method: str = "shah", *,
                                setup: str = "eye-in-hand") -> tuple[np.ndarray, np.ndarray]:
    """(mount, board) from cv2.calibrateRobotWorldHandEye, which solves A X = Z B for both at once.

    OpenCV's frames: A = world -> camera, B = base -> gripper, X = base -> world, Z = gripper -> camera.
    Eye-in-hand: world = the board, A = T_cam_board, B = T_end_base; it returns Z = T_cam_end and
    X = T_board_base, i.e. T_end_cam = Z^-1 and T_base_board = X^-1. Eye-to-hand: the board rides on the
    gripper and the camera on the base, so the two robot frames swap: B = T_base_end, Z = T_cam_base and
    X = T_board_end; it gives T_base_cam = Z^-1 and T_end_board = X^-1. Returns (T_end_cam, T_base_board)
    or (T_base_cam, T_end_board).
    """
    import cv2

    if method not in OPENCV_ROBOT_WORLD_METHODS:
        raise ValueError(f"opencv_robot_world_hand_eye: method must be one of {OPENCV_ROBOT_WORLD_METHODS}, "
                         f"got {method!r}")
    E, M = _check_poses(end_poses, marker_poses)
    _solver_end_poses(E, setup)  # checks setup
    B = np.stack([invert(e) for e in E]) if setup == "eye-in-hand" else E
    flag = getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{method.upper()}")
    R_x, t_x, R_z, t_z = cv2.calibrateRobotWorldHandEye([m[:3, :3] for m in M], [m[:3, 3:] for m in M],
                                                        [b[:3, :3] for b in B], [b[:3, 3:] for b in B], method=flag)
    return invert(make_transform(R_z, t_z.reshape(3))), invert(make_transform(R_x, t_x.reshape(3)))
