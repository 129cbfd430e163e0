"""Hand-eye calibration files: read robot/marker pose pairs from JSON, calibrate, write the result.

Pose file (units: metres), either a list of entries or an object holding one:

  [ {"end": POSE, "marker": POSE}, ... ]                    # one entry per robot pose, >= 3 (10-20 advised)
  {"poses": [ ... as above ... ], "truth": POSE}            # "truth": T_end_cam when known (synthetic sets)

  "end":    T_base_end, the end-effector (flange) pose in the robot base frame, as the robot reports it
  "marker": T_cam_marker, the board's pose in the camera (optical) frame, e.g. cv2.solvePnP's rvec/tvec
  POSE:     a 4x4 row-major matrix [[r00, r01, r02, x], ..., [0, 0, 0, 1]]
            or {"position": [x, y, z], "quaternion": [qx, qy, qz, qw]} (scalar last, as in ROS)

Result file: {"T_end_cam": 4x4 (maps camera-frame points into the end-effector frame),
"position"/"quaternion" of the same transform, "method", "pairs", "num_poses", "poses_file", "residuals"
(rms/mean/max of the per-pair A X vs X B rotation in degrees and translation in mm), "per_pair"
([i, j, rotation_deg, translation_mm] each) and, when the pose file has a truth, "error_vs_truth".
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from jaxgrasp.robot.handeye import HandEyeResiduals, calibrate_hand_eye, hand_eye_residuals, opencv_hand_eye
from jaxgrasp.robot.synthetic import (
    MODERATE_ROTATION_NOISE_DEG,
    MODERATE_TRANSLATION_NOISE_MM,
    PoseSet,
    synthetic_poses,
)
from jaxgrasp.robot.transforms import pose_from_json, pose_to_json, transform_error

METHOD = "Park-Martin rotation, QR least-squares translation"


def load_poses(path) -> PoseSet:
    """The pose set of a pose file (format in the module docstring); errors name the file and the entry."""
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such pose file") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    truth = None
    if isinstance(data, dict):
        if "poses" not in data:
            raise ValueError(f"{path}: a JSON object must hold a 'poses' list (keys found: {sorted(data)})")
        truth = pose_from_json(data["truth"], f"{path}: truth") if data.get("truth") is not None else None
        data = data["poses"]
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of {{'end': ..., 'marker': ...}} entries, got {type(data).__name__}")
    end, marker = [], []
    for i, entry in enumerate(data):
        if not isinstance(entry, dict) or not {"end", "marker"} <= set(entry):
            raise ValueError(f"{path}: entry {i} must be an object with 'end' and 'marker' poses, got {entry!r:.80}")
        end.append(pose_from_json(entry["end"], f"{path}: entry {i} 'end'"))
        marker.append(pose_from_json(entry["marker"], f"{path}: entry {i} 'marker'"))
    shape = (0, 4, 4)
    return PoseSet(np.stack(end) if end else np.zeros(shape), np.stack(marker) if marker else np.zeros(shape), truth)


def save_poses(path, poses: PoseSet, form: str = "matrix") -> pathlib.Path:
    """Write a pose file; form 'matrix' or 'quaternion' for every pose. The truth, if any, is written too."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    entries = [{"end": pose_to_json(e, form), "marker": pose_to_json(m, form)}
               for e, m in zip(poses.end_poses, poses.marker_poses)]
    data = entries if poses.T_end_cam is None else {"poses": entries, "truth": pose_to_json(poses.T_end_cam, form)}
    path.write_text(json.dumps(data, indent=1))
    return path


@dataclasses.dataclass(frozen=True, eq=False)
class CalibrationReport:
    """What a calibration run found: T_end_cam, its residuals, the error against the truth when known
    (degrees, mm) and OpenCV's Park-Martin error on the same poses for reference, and where it was written."""

    T_end_cam: np.ndarray
    residuals: HandEyeResiduals
    num_poses: int
    error: tuple[float, float] | None = None
    opencv_error: tuple[float, float] | None = None
    out_path: pathlib.Path | None = None
    pairs: str = "all"

    def text(self) -> str:
        T = self.T_end_cam
        q = pose_to_json(T, "quaternion")["quaternion"]
        lines = [f"{METHOD}, {self.num_poses} poses, {self.pairs} pose pairs",
                 "T_end_cam (camera pose in the end-effector frame, metres):",
                 *("  " + " ".join(f"{v:10.6f}" for v in row) for row in T),
                 f"  position {np.round(T[:3, 3], 6).tolist()} m, quaternion (x, y, z, w) {np.round(q, 6).tolist()}",
                 "residuals of A X vs X B per pose pair (largest first):", self.residuals.table(8),
                 "poses with the largest mean translation residual: "
                 + ", ".join(f"#{i} {mm:.3f} mm" for i, mm in self.residuals.worst_poses(3))]
        if self.error is not None:
            lines.append(f"error against the truth: {self.error[0]:.4f} deg, {self.error[1]:.3f} mm")
        if self.opencv_error is not None:
            lines.append(f"cv2.calibrateHandEye (PARK) on the same poses: {self.opencv_error[0]:.4f} deg, "
                         f"{self.opencv_error[1]:.3f} mm")
        if self.out_path is not None:
            lines.append(f"result written to {self.out_path}")
        return "\n".join(lines)


def calibrate_poses(poses: PoseSet, out_path=None, *, pairs: str = "all", poses_file=None) -> CalibrationReport:
    """Calibrate a pose set, compare with the truth if it has one, and write the result file if out_path."""
    X = calibrate_hand_eye(list(poses.end_poses), list(poses.marker_poses), pairs=pairs)
    res = hand_eye_residuals(list(poses.end_poses), list(poses.marker_poses), X, pairs=pairs)
    error = opencv_error = None
    if poses.T_end_cam is not None:
        error = transform_error(X, poses.T_end_cam)
        opencv_error = transform_error(opencv_hand_eye(poses.end_poses, poses.marker_poses, "park"), poses.T_end_cam)
    if out_path is not None:
        out_path = pathlib.Path(out_path)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        result = {"T_end_cam": X.tolist(), **pose_to_json(X, "quaternion"), "method": METHOD, "pairs": pairs,
                  "num_poses": len(poses.end_poses), "poses_file": None if poses_file is None else str(poses_file),
                  "residuals": res.summary(),
                  "per_pair": [[int(i), int(j), float(r), float(t)]
                               for (i, j), r, t in zip(res.pairs, res.rotation_deg, res.translation_mm)]}
        if error is not None:
            result["error_vs_truth"] = {"rotation_deg": error[0], "translation_mm": error[1],
                                        "opencv_park_rotation_deg": opencv_error[0],
                                        "opencv_park_translation_mm": opencv_error[1]}
        out_path.write_text(json.dumps(result, indent=1))
    return CalibrationReport(X, res, len(poses.end_poses), error, opencv_error, out_path, pairs)


def calibrate_file(poses_path, out_path, *, pairs: str = "all") -> CalibrationReport:
    """`calibrate_poses` of a pose file."""
    return calibrate_poses(load_poses(poses_path), out_path, pairs=pairs, poses_file=poses_path)


def run_demo(out_dir, *, num_poses: int = 20, seed: int = 0,
             rotation_noise_deg: float = MODERATE_ROTATION_NOISE_DEG,
             translation_noise_mm: float = MODERATE_TRANSLATION_NOISE_MM,
             pairs: str = "all") -> tuple[pathlib.Path, CalibrationReport]:
    """Write a synthetic pose file with a known truth to out_dir/hand_eye_demo_poses.json, calibrate it and
    write out_dir/hand_eye_demo_result.json. Returns (poses path, report)."""
    poses = synthetic_poses(num_poses, seed, rotation_noise_deg=rotation_noise_deg,
                            translation_noise_mm=translation_noise_mm)
    poses_path = save_poses(pathlib.Path(out_dir) / "hand_eye_demo_poses.json", poses, form="quaternion")
    return poses_path, calibrate_file(poses_path, pathlib.Path(out_dir) / "hand_eye_demo_result.json", pairs=pairs)
