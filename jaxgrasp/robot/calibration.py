"""Hand-eye calibration files: read robot/marker pose pairs (or robot poses and board images) from JSON,
calibrate either mount, write the result.

Pose file (units: metres), either a list of entries or an object holding one:

  [ {"end": POSE, "marker": POSE}, ... ]                    # one entry per robot pose, >= 3 (10-20 advised)
  {"poses": [ ... as above ... ], "truth": POSE}            # "truth": the answer when known (synthetic sets)

  "end":    T_base_end, the end-effector (flange) pose in the robot base frame, as the robot reports it
  "marker": T_cam_marker, the board's pose in the camera (optical) frame, e.g. cv2.solvePnP's rvec/tvec
  POSE:     a 4x4 row-major matrix [[r00, r01, r02, x], ..., [0, 0, 0, 1]]
            or {"position": [x, y, z], "quaternion": [qx, qy, qz, qw]} (scalar last, as in ROS)

Image pose file (`train.calibrate --images DIR`; default DIR/poses.json): the robot pose at which each
image was taken, the board's pose coming from the image itself (jaxgrasp.robot.charuco):

  {"setup": "eye-in-hand" | "eye-to-hand",                  # optional; --setup must agree with it
   "poses": [ {"image": "pose_00.png", "end": POSE}, ... ],  # image names relative to DIR
   "truth": POSE}                                            # optional, as above
  (or just the list of entries)

Both files mean the same for both mounts: "end" is always T_base_end as the robot reports it. The truth
and the answer are T_end_cam for eye-in-hand (camera on the flange, board on the table) and T_base_cam for
eye-to-hand (camera fixed, board on the gripper).

Result file: {"setup", "T_end_cam" or "T_base_cam": 4x4 (maps camera-frame points into the end-effector
or base frame), "position"/"quaternion" of the same transform, "method", "pairs", "num_poses",
"poses_file", "residuals" (rms/mean/max of the per-pair A X vs X B rotation in degrees and translation
in mm), "per_pair" ([i, j, rotation_deg, translation_mm] each), "opencv" (how far OpenCV's solvers on the
same poses are from this result: cv2.calibrateHandEye PARK and TSAI, cv2.calibrateRobotWorldHandEye SHAH,
degrees and mm), and, when the pose file has a truth, "error_vs_truth" (this result's and OpenCV's).
From images also "board", "intrinsics", "images" (per used image: name, corners, reprojection rms px,
the board pose T_cam_board found in it)
and "skipped_images" (those left out by --skip-undetected, with the reason).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import numpy as np

from jaxgrasp.robot.files import read_json_file
from jaxgrasp.robot.handeye import (
    SETUPS,
    HandEyeError,
    HandEyeResiduals,
    calibrate_hand_eye,
    hand_eye_residuals,
    opencv_hand_eye,
    opencv_robot_world_hand_eye,
)
from jaxgrasp.robot.synthetic import (
    MODERATE_ROTATION_NOISE_DEG,
    MODERATE_TRANSLATION_NOISE_MM,
    PoseSet,
    synthetic_poses,
)
from jaxgrasp.robot.transforms import as_transform, pose_from_json, pose_to_json, transform_error

METHOD = "Park-Martin rotation, QR least-squares translation"
RESULT_NAME = {"eye-in-hand": "T_end_cam", "eye-to-hand": "T_base_cam"}
MEANING = {"eye-in-hand": "camera pose in the end-effector frame", "eye-to-hand": "camera pose in the robot base frame"}


def _pose_file(path, what: str) -> tuple[pathlib.Path, Any, np.ndarray | None, dict]:
    """(path, its entries, the truth or None, the enclosing object or {}) of a pose file: a list of entries,
    or an object holding them under 'poses' with an optional 'truth'."""
    path, data = read_json_file(path, what)
    if not isinstance(data, dict):
        return path, data, None, {}
    if "poses" not in data:
        raise ValueError(f"{path}: a JSON object must hold a 'poses' list (keys found: {sorted(data)})")
    truth = pose_from_json(data["truth"], f"{path}: truth") if data.get("truth") is not None else None
    return path, data["poses"], truth, data


def load_poses(path, setup: str = "eye-in-hand") -> PoseSet:
    """The pose set of a pose file (format in the module docstring); errors name the file and the entry."""
    path, data, truth, _ = _pose_file(path, "pose file")
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of {{'end': ..., 'marker': ...}} entries, got {type(data).__name__}")
    end, marker = [], []
    for i, entry in enumerate(data):
        if isinstance(entry, dict) and "image" in entry and "marker" not in entry:
            raise ValueError(f"{path}: entry {i} names an image ({entry['image']!r}) instead of a marker pose: this "
                             "is an image pose file; give the images with --images DIR")
        if not isinstance(entry, dict) or not {"end", "marker"} <= set(entry):
            raise ValueError(f"{path}: entry {i} must be an object with 'end' and 'marker' poses, got {entry!r:.80}")
        end.append(pose_from_json(entry["end"], f"{path}: entry {i} 'end'"))
        marker.append(pose_from_json(entry["marker"], f"{path}: entry {i} 'marker'"))
    shape = (0, 4, 4)
    return PoseSet(np.stack(end) if end else np.zeros(shape), np.stack(marker) if marker else np.zeros(shape), truth,
                   setup=setup)


def save_poses(path, poses: PoseSet, form: str = "matrix") -> pathlib.Path:
    """Write a pose file; form 'matrix' or 'quaternion' for every pose. The truth, if any, is written too."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    entries = [{"end": pose_to_json(e, form), "marker": pose_to_json(m, form)}
               for e, m in zip(poses.end_poses, poses.marker_poses)]
    data = entries if poses.truth is None else {"poses": entries, "truth": pose_to_json(poses.truth, form)}
    path.write_text(json.dumps(data, indent=1))
    return path


def load_image_poses(path) -> tuple[list[str], np.ndarray, np.ndarray | None, str | None]:
    """(image names, T_base_end (N, 4, 4), truth or None, setup or None) of an image pose file (module
    docstring); errors name the file and the entry."""
    path, data, truth, header = _pose_file(path, "pose file (the robot pose of each image; see --help)")
    setup = header.get("setup")
    if setup is not None and setup not in SETUPS:
        raise ValueError(f"{path}: setup {setup!r}: expected one of {SETUPS}")
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of {{'image': ..., 'end': ...}} entries, got {type(data).__name__}")
    names, end = [], []
    for i, entry in enumerate(data):
        if not isinstance(entry, dict) or not {"image", "end"} <= set(entry):
            raise ValueError(f"{path}: entry {i} must be an object with 'image' (a file name) and 'end' "
                             f"(T_base_end), got {entry!r:.80}")
        if "marker" in entry:
            raise ValueError(f"{path}: entry {i} has both 'image' and 'marker': the board pose comes from the image")
        names.append(str(entry["image"]))
        end.append(pose_from_json(entry["end"], f"{path}: entry {i} ({entry['image']}) 'end'"))
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"{path}: images listed more than once: {', '.join(repeated)}")
    return names, np.stack(end) if end else np.zeros((0, 4, 4)), truth, setup


def save_image_poses(path, names, end_poses, *, truth=None, setup: str | None = None,
                     form: str = "quaternion") -> pathlib.Path:
    """Write an image pose file (module docstring)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"poses": [{"image": n, "end": pose_to_json(e, form)} for n, e in zip(names, end_poses)]}
    if setup is not None:
        data = {"setup": setup, **data}
    if truth is not None:
        data["truth"] = pose_to_json(truth, form)
    path.write_text(json.dumps(data, indent=1))
    return path


@dataclasses.dataclass(frozen=True, eq=False)
class CalibrationReport:
    """What a calibration run found: the transform (T_end_cam eye-in-hand, T_base_cam eye-to-hand), its
    residuals, the error against the truth when known (degrees, mm), OpenCV's solvers on the same poses
    (`opencv`: name -> {'vs_ours': (deg, mm), 'vs_truth': (deg, mm) when known}), the images used and
    left out when calibrating from images, and where it was written."""

    transform: np.ndarray
    residuals: HandEyeResiduals
    num_poses: int
    error: tuple[float, float] | None = None
    opencv_error: tuple[float, float] | None = None  # cv2.calibrateHandEye PARK against the truth
    out_path: pathlib.Path | None = None
    pairs: str = "all"
    setup: str = "eye-in-hand"
    opencv: dict = dataclasses.field(default_factory=dict)
    images: list[dict] | None = None
    skipped: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def name(self) -> str:
        return RESULT_NAME[self.setup]

    @property
    def T_end_cam(self) -> np.ndarray:
        if self.setup != "eye-in-hand":
            raise AttributeError(f"a {self.setup} calibration finds T_base_cam, not T_end_cam")
        return self.transform

    @property
    def T_base_cam(self) -> np.ndarray:
        if self.setup != "eye-to-hand":
            raise AttributeError(f"an {self.setup} calibration finds T_end_cam, not T_base_cam")
        return self.transform

    def pose_label(self, i: int) -> str:
        return f"#{i} ({self.images[i]['image']})" if self.images else f"#{i}"

    def text(self) -> str:
        T = self.transform
        q = pose_to_json(T, "quaternion")["quaternion"]
        lines = [f"{self.setup}: {METHOD}, {self.num_poses} poses, {self.pairs} pose pairs"]
        if self.images:
            reproj = np.array([im["reprojection_rms_px"] for im in self.images])
            corners = np.array([im["corners"] for im in self.images])
            lines.append(f"board found in {len(self.images)} images: {corners.min()}-{corners.max()} corners, "
                         f"reprojection rms {reproj.mean():.3f} px mean, {reproj.max():.3f} px max")
        for why in self.skipped.values():
            lines.append(f"left out (--skip-undetected): {why}")
        lines += [f"{self.name} ({MEANING[self.setup]}, metres):",
                  *("  " + " ".join(f"{v:10.6f}" for v in row) for row in T),
                  f"  position {np.round(T[:3, 3], 6).tolist()} m, quaternion (x, y, z, w) {np.round(q, 6).tolist()}",
                  "residuals of A X vs X B per pose pair (largest first):", self.residuals.table(8),
                  "poses with the largest mean translation residual: "
                  + ", ".join(f"{self.pose_label(i)} {mm:.3f} mm" for i, mm in self.residuals.worst_poses(3))]
        if self.error is not None:
            lines.append(f"error against the truth: {self.error[0]:.4f} deg, {self.error[1]:.3f} mm")
        for name, result in self.opencv.items():
            if "failed" in result:
                lines.append(f"{name} on the same poses: failed ({result['failed']})")
                continue
            deg, mm = result["vs_ours"]
            line = f"{name} on the same poses: {deg:.4f} deg, {mm:.3f} mm from this result"
            if "vs_truth" in result:
                line += f"; {result['vs_truth'][0]:.4f} deg, {result['vs_truth'][1]:.3f} mm from the truth"
            lines.append(line)
        if self.out_path is not None:
            lines.append(f"result written to {self.out_path}")
        return "\n".join(lines)


def opencv_comparison(end_poses, marker_poses, X, setup: str, truth=None) -> dict:
    """OpenCV's solvers on the same poses: distance from X (and from the truth when given), degrees and mm;
    {'failed': why} for a solver that raises or returns no rigid transform (inconsistent poses can do that)."""
    import cv2

    solvers = {"cv2.calibrateHandEye PARK": lambda: opencv_hand_eye(end_poses, marker_poses, "park", setup=setup),
               "cv2.calibrateHandEye TSAI": lambda: opencv_hand_eye(end_poses, marker_poses, "tsai", setup=setup),
               "cv2.calibrateRobotWorldHandEye SHAH":
                   lambda: opencv_robot_world_hand_eye(end_poses, marker_poses, "shah", setup=setup)[0]}
    out = {}
    for name, solve in solvers.items():
        try:
            Y = as_transform(solve(), name)
        except (ValueError, cv2.error) as exc:
            out[name] = {"failed": str(exc).strip().splitlines()[0]}
            continue
        out[name] = {"vs_ours": transform_error(Y, X), "transform": Y}
        if truth is not None:
            out[name]["vs_truth"] = transform_error(Y, truth)
    return out


def calibrate_poses(poses: PoseSet, out_path=None, *, pairs: str = "all", poses_file=None,
                    setup: str | None = None, images: list[dict] | None = None,
                    extra: dict | None = None, skipped: dict | None = None) -> CalibrationReport:
    """Calibrate a pose set for its mount (`setup`, default the set's), compare with the truth if it has
    one and with OpenCV's solvers, and write the result file if out_path."""
    setup = setup or poses.setup
    E, M = list(poses.end_poses), list(poses.marker_poses)
    try:
        X = calibrate_hand_eye(E, M, pairs=pairs, setup=setup)
    except HandEyeError as exc:  # too few or degenerate poses: say which file holds them
        raise exc if poses_file is None else HandEyeError(f"{poses_file}: {exc}") from exc
    res = hand_eye_residuals(E, M, X, pairs=pairs, setup=setup)
    truth = poses.truth
    error = transform_error(X, truth) if truth is not None else None
    opencv = opencv_comparison(E, M, X, setup, truth)
    opencv_error = opencv["cv2.calibrateHandEye PARK"].get("vs_truth")
    if out_path is not None:
        out_path = pathlib.Path(out_path)
        out_path.parent.mkdir(parents=True, exist_ok=True)
        result = {"setup": setup, RESULT_NAME[setup]: X.tolist(), **pose_to_json(X, "quaternion"), "method": METHOD,
                  "pairs": pairs, "num_poses": len(E), "poses_file": None if poses_file is None else str(poses_file),
                  "residuals": res.summary(),
                  "per_pair": [[int(i), int(j), float(r), float(t)]
                               for (i, j), r, t in zip(res.pairs, res.rotation_deg, res.translation_mm)],
                  "opencv": {name: r if "failed" in r else
                             {"rotation_deg": r["vs_ours"][0], "translation_mm": r["vs_ours"][1],
                              RESULT_NAME[setup]: r["transform"].tolist()} for name, r in opencv.items()}}
        if error is not None:
            park = opencv_error or (float("nan"), float("nan"))
            result["error_vs_truth"] = {"rotation_deg": error[0], "translation_mm": error[1],
                                        "opencv_park_rotation_deg": park[0], "opencv_park_translation_mm": park[1],
                                        **{name: {"rotation_deg": r["vs_truth"][0], "translation_mm": r["vs_truth"][1]}
                                           for name, r in opencv.items() if "vs_truth" in r}}
        if images is not None:
            result["images"] = images
            result["skipped_images"] = dict(skipped or {})
        result.update(extra or {})
        out_path.write_text(json.dumps(result, indent=1))
    opencv = {name: {k: v for k, v in r.items() if k != "transform"} for name, r in opencv.items()}
    return CalibrationReport(X, res, len(E), error, opencv_error, out_path, pairs, setup, opencv, images,
                             dict(skipped or {}))


def calibrate_file(poses_path, out_path, *, pairs: str = "all", setup: str = "eye-in-hand") -> CalibrationReport:
    """`calibrate_poses` of a pose file."""
    return calibrate_poses(load_poses(poses_path, setup), out_path, pairs=pairs, poses_file=poses_path)


def detect_boards(images_dir, names, spec, intrinsics, distortion=None, *, skip_undetected: bool = False,
                  say=None) -> tuple[list[int], list, dict[str, str]]:
    """Find the board in each named image of `images_dir`: (indices kept, their BoardDetections, skipped
    name -> reason). Missing files and images without a usable board raise BoardNotFoundError naming
    every such image, unless `skip_undetected` (then they are left out and returned as skipped)."""
    from jaxgrasp.robot.charuco import BoardNotFoundError, detect_board, read_image

    images_dir = pathlib.Path(images_dir)
    kept, detections, failed = [], [], {}
    for i, name in enumerate(names):
        path = images_dir / name
        try:
            if not path.is_file():
                raise BoardNotFoundError(f"{path}: no such image (listed in the pose file)")
            detections.append(detect_board(read_image(path), spec, intrinsics, distortion, name=str(path)))
            kept.append(i)
        except BoardNotFoundError as exc:
            failed[name] = str(exc)
    if failed and not skip_undetected:
        raise BoardNotFoundError(f"the board ({spec}) was not found in {len(failed)} of {len(names)} images:\n  "
                                 + "\n  ".join(failed.values())
                                 + "\nretake those images, fix --board/--intrinsics, or leave them out with "
                                   "--skip-undetected")
    if say is not None:
        for why in failed.values():
            say(f"left out: {why}")
    return kept, detections, failed


def calibrate_images(images_dir, poses_path, spec, intrinsics, distortion=None, *, out_path=None,
                     setup: str | None = None, pairs: str = "all", skip_undetected: bool = False) -> CalibrationReport:
    """Calibrate from board images and the robot poses they were taken at (image pose file, module
    docstring): the board's pose in each image (jaxgrasp.robot.charuco), then `calibrate_poses`."""
    names, end, truth, file_setup = load_image_poses(poses_path)
    if setup is not None and file_setup is not None and setup != file_setup:
        raise ValueError(f"--setup {setup}, but {poses_path} says its poses are {file_setup}")
    setup = setup or file_setup or "eye-in-hand"
    if len(names) == 0:
        raise ValueError(f"{poses_path}: no poses")
    kept, detections, skipped = detect_boards(images_dir, names, spec, intrinsics, distortion,
                                              skip_undetected=skip_undetected)
    poses = PoseSet(end[kept], np.stack([d.T_cam_board for d in detections]) if detections else np.zeros((0, 4, 4)),
                    truth, setup=setup)
    images = [{"image": names[i], **d.summary()} for i, d in zip(kept, detections)]
    K = intrinsics
    extra = {"board": str(spec), "images_dir": str(images_dir),
             "intrinsics": {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width, "height": K.height,
                            "distortion": None if distortion is None else np.asarray(distortion).tolist()}}
    return calibrate_poses(poses, out_path, pairs=pairs, poses_file=poses_path, setup=setup, images=images,
                           extra=extra, skipped=skipped)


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


DEMO_BOARD = "charuco:7,5,0.03,0.022,DICT_5X5_100"


def write_image_demo(out_dir, *, setup: str = "eye-in-hand", num_poses: int = 12, seed: int = 0,
                     board: str = DEMO_BOARD, intrinsics=None) -> pathlib.Path:
    """A synthetic image set in `out_dir`: `num_poses` 640x480 views of a ChArUco board rendered at known
    poses of one mount (jaxgrasp.robot.synthetic.mount_poses), `poses.json` (image pose file, with the
    truth) and `intrinsics.json`. Returns out_dir; calibrate it with
    `python -m train.calibrate --images out_dir --board BOARD --intrinsics out_dir/intrinsics.json`."""
    import cv2

    from jaxgrasp.robot.camera import REALSENSE_D435_640X480
    from jaxgrasp.robot.charuco import BoardSpec, render_view
    from jaxgrasp.robot.synthetic import board_views, mount_poses

    spec = BoardSpec.parse(board) if isinstance(board, str) else board
    K = intrinsics or REALSENSE_D435_640X480
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    poses = mount_poses(board_views(num_poses, seed, spec.size_m), setup)
    rng = np.random.default_rng(seed)
    names = []
    for i, view in enumerate(poses.marker_poses):
        names.append(f"pose_{i:02d}.png")
        cv2.imwrite(str(out_dir / names[-1]), render_view(spec, K, view, (K.width or 640, K.height or 480), rng=rng))
    save_image_poses(out_dir / "poses.json", names, poses.end_poses, truth=poses.truth, setup=setup)
    (out_dir / "intrinsics.json").write_text(json.dumps(
        {"fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy, "width": K.width or 640, "height": K.height or 480,
         "distortion": [0.0] * 5}, indent=1))
    return out_dir
