"""Synthetic pose sets with a known camera mount, for tests and the calibration demos.

Scene: a marker board lies on the table 0.55 m in front of the robot base (z up); the camera, mounted on
the end effector by the known T_end_cam, looks at it from 0.35-0.6 m, tilted up to 35 deg off vertical
from a random side and rolled +-60 deg about its optical axis (the spread a careful manual or scripted
calibration run covers). Marker poses get the detector's noise: a random rotation of N(0, sigma) per
axis (rotation vector, degrees) and N(0, sigma) per axis on the translation (mm); end-effector poses can
get robot noise the same way (0 by default: robot kinematics repeat to ~0.05 mm).

"Moderate noise" here is 0.05 deg and 0.3 mm per axis (standard deviations) on the marker pose, i.e. a
rotation error of ~0.08 deg and a translation error of ~0.5 mm in size: about what a ChArUco board of
~20-30 mm squares detected at ~0.45 m by a 640x480 camera (1/4-1/2 px corner noise) gives.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from jaxgrasp.robot.transforms import invert, make_transform

MODERATE_ROTATION_NOISE_DEG = 0.05
MODERATE_TRANSLATION_NOISE_MM = 0.3

# A D435-like camera mount on a parallel-jaw hand: 6 cm to the side, 5 cm forward, turned 90 deg about the
# flange axis and tilted 5 deg so it sees between the fingers.
DEFAULT_T_END_CAM = make_transform(Rotation.from_euler("zx", [90.0, -5.0], degrees=True).as_matrix(),
                                   [0.06, -0.015, 0.05])
DEFAULT_T_BASE_MARKER = make_transform(Rotation.from_euler("z", 12.0, degrees=True).as_matrix(), [0.55, 0.05, 0.0])


@dataclasses.dataclass(frozen=True, eq=False)
class PoseSet:
    """End-effector poses T_base_end_i and marker poses T_cam_marker_i (each (N, 4, 4)); the truth when known.

    `truth` is the transform calibration looks for (T_end_cam eye-in-hand, T_base_cam eye-to-hand) and
    `board` the board's fixed pose (T_base_marker eye-in-hand, T_end_marker eye-to-hand, on the gripper).
    """

    end_poses: np.ndarray
    marker_poses: np.ndarray
    truth: np.ndarray | None = None
    board: np.ndarray | None = None
    setup: str = "eye-in-hand"

    @property
    def T_end_cam(self) -> np.ndarray | None:
        return self.truth if self.setup == "eye-in-hand" else None

    @property
    def T_base_marker(self) -> np.ndarray | None:
        return self.board if self.setup == "eye-in-hand" else None

    @property
    def T_base_cam(self) -> np.ndarray | None:
        return self.truth if self.setup == "eye-to-hand" else None


def synthetic_poses(n: int = 15, seed: int = 0, *, rotation_noise_deg: float = MODERATE_ROTATION_NOISE_DEG,
                    translation_noise_mm: float = MODERATE_TRANSLATION_NOISE_MM, robot_rotation_noise_deg: float = 0.0,
                    robot_translation_noise_mm: float = 0.0, T_end_cam=None, T_base_marker=None) -> PoseSet:
    """n noisy eye-in-hand poses of the scene above, deterministic in `seed`; the truth is kept in the set."""
    if n < 1:
        raise ValueError(f"synthetic_poses: n must be positive, got {n}")
    rng = np.random.default_rng(seed)
    X = DEFAULT_T_END_CAM if T_end_cam is None else np.asarray(T_end_cam, dtype=np.float64)
    W = DEFAULT_T_BASE_MARKER if T_base_marker is None else np.asarray(T_base_marker, dtype=np.float64)
    X_inv = invert(X)
    end, marker = [], []
    for _ in range(n):
        tilt, azimuth = np.radians(rng.uniform(0.0, 35.0)), rng.uniform(0.0, 2 * np.pi)
        distance = rng.uniform(0.35, 0.6)
        offset = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
        eye = W[:3, 3] + distance * (W[:3, :3] @ offset)  # above the board, about its normal (z)
        target = W[:3, 3] + rng.normal(0.0, 0.03, 3)  # look near, not exactly at, the board centre
        T_base_cam = make_transform(_look_at(eye, target, rng.uniform(-60.0, 60.0)), eye)
        E = T_base_cam @ X_inv
        M = invert(T_base_cam) @ W
        end.append(_perturb(E, rng, robot_rotation_noise_deg, robot_translation_noise_mm))
        marker.append(_perturb(M, rng, rotation_noise_deg, translation_noise_mm))
    return PoseSet(np.stack(end), np.stack(marker), X.copy(), W.copy())


# Eye-to-hand: a camera on a stand 0.6 m above the table, beside the robot, looking down and forward at the
# work area; the board on a plate on the flange, its face along the flange's z (the approach) and 3 cm out.
DEFAULT_T_BASE_CAM = make_transform(
    Rotation.from_euler("xyz", [180.0 + 25.0, 0.0, -90.0], degrees=True).as_matrix(), [0.45, -0.45, 0.6])
DEFAULT_T_END_BOARD = make_transform(Rotation.from_euler("z", 30.0, degrees=True).as_matrix(), [-0.105, -0.075, 0.03])


def board_views(n: int, seed: int, board_size_m: tuple[float, float]) -> np.ndarray:
    """(n, 4, 4) exact poses T_cam_board of a camera facing a board of the given size (x, y metres; the
    board frame of jaxgrasp.robot.charuco: origin at a corner, z into the board): 0.35-0.6 m from its
    centre, tilted up to 35 deg off its normal from a random side, rolled +-60 deg, aiming within ~2 cm of
    the centre. Deterministic in `seed`."""
    rng = np.random.default_rng(seed)
    centre = np.array([board_size_m[0] / 2, board_size_m[1] / 2, 0.0])
    views = []
    for _ in range(n):
        tilt, azimuth = np.radians(rng.uniform(0.0, 35.0)), rng.uniform(0.0, 2 * np.pi)
        distance = rng.uniform(0.35, 0.6)
        eye = centre + distance * np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth),
                                            -np.cos(tilt)])  # in front of the face: -z
        target = centre + np.r_[rng.normal(0.0, 0.02, 2), 0.0]
        views.append(invert(make_transform(_look_at(eye, target, rng.uniform(-60.0, 60.0)), eye)))
    return np.stack(views)


def mount_poses(views, setup: str = "eye-in-hand", *, truth=None, board=None) -> PoseSet:
    """The exact robot poses at which a camera sees the board at `views` (T_cam_board_i), for one mount.

    Eye-in-hand: the board lies on the table at `board` = T_base_board (default: DEFAULT_T_BASE_MARKER
    with the board's face up) and the camera rides on the flange at `truth` = T_end_cam (default
    DEFAULT_T_END_CAM): T_base_end_i = T_base_board V_i^-1 T_end_cam^-1. Eye-to-hand: the camera stands at
    `truth` = T_base_cam (DEFAULT_T_BASE_CAM), the board rides on the flange at `board` = T_end_board
    (DEFAULT_T_END_BOARD): T_base_end_i = T_base_cam V_i T_end_board^-1.
    """
    V = np.asarray(views, dtype=np.float64)
    if setup == "eye-in-hand":
        X = DEFAULT_T_END_CAM if truth is None else np.asarray(truth, dtype=np.float64)
        W = (DEFAULT_T_BASE_MARKER @ make_transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # face up: z down
             if board is None else np.asarray(board, dtype=np.float64))
        end = np.stack([W @ invert(v) @ invert(X) for v in V])
    elif setup == "eye-to-hand":
        X = DEFAULT_T_BASE_CAM if truth is None else np.asarray(truth, dtype=np.float64)
        W = DEFAULT_T_END_BOARD if board is None else np.asarray(board, dtype=np.float64)
        end = np.stack([X @ v @ invert(W) for v in V])
    else:
        raise ValueError(f"setup={setup!r}: expected eye-in-hand or eye-to-hand")
    return PoseSet(end, V.copy(), X.copy(), W.copy(), setup)


def _look_at(eye, target, roll_deg: float) -> np.ndarray:
    """Camera rotation (optical frame: z forward, y down the image) looking from eye at target, rolled."""
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    return R @ Rotation.from_euler("z", roll_deg, degrees=True).as_matrix()


def _perturb(T, rng, rotation_deg: float, translation_mm: float) -> np.ndarray:
    if rotation_deg == 0 and translation_mm == 0:
        return T
    dR = Rotation.from_rotvec(np.radians(rng.normal(0.0, rotation_deg, 3))).as_matrix()
    return make_transform(dR @ T[:3, :3], T[:3, 3] + rng.normal(0.0, translation_mm / 1000.0, 3))
