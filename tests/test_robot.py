"""jaxgrasp.robot: camera model, grasp frame convention, hand-eye calibration (vs truth and vs OpenCV),
degenerate input, the base <- end <- camera <- grasp chain, and train.calibrate on JSON files."""

import json
import pathlib
import re
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxgrasp.grasp import Grasp
from jaxgrasp.robot import (
    REALSENSE_D435_640X480,
    CameraGrasp,
    CameraIntrinsics,
    HandEyeError,
    calibrate_hand_eye,
    depth_at,
    grasp_in_base,
    grasp_pose_in_camera,
    hand_eye_residuals,
    invert,
    make_transform,
    matrix_to_quaternion,
    opencv_hand_eye,
    pixel_grasp_in_base,
    quaternion_to_matrix,
    transform_error,
)
from jaxgrasp.robot.calibration import load_poses, save_poses
from jaxgrasp.robot.synthetic import (
    MODERATE_ROTATION_NOISE_DEG,
    MODERATE_TRANSLATION_NOISE_MM,
    PoseSet,
    synthetic_poses,
)

REPO = pathlib.Path(__file__).resolve().parents[1]
K = REALSENSE_D435_640X480
K_ODD = CameraIntrinsics(fx=600.0, fy=650.0, cx=318.2, cy=244.7)  # fx != fy catches swapped axes
SEEDS = range(10)
N_POSES = 20


# ------------------------------------------------------------------------------------------ no jax


def test_robot_package_imports_no_jax():
    code = ("import sys, jaxgrasp.robot, jaxgrasp.robot.calibration, jaxgrasp.robot.charuco, train.calibrate; "
            "bad = sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'flax', 'optax', 'orbax'))); "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
    for path in (REPO / "jaxgrasp" / "robot").glob("*.py"):
        assert not re.search(r"^\s*(import|from)\s+(jax|flax|optax|orbax)\b", path.read_text(), re.M), path


# ------------------------------------------------------------------------------------------ camera


@pytest.mark.parametrize("camera", [K, K_ODD])
def test_deproject_project_round_trip(camera):
    rng = np.random.default_rng(0)
    x, y, z = rng.uniform(0, 640, 50), rng.uniform(0, 480, 50), rng.uniform(0.2, 2.0, 50)
    p = camera.deproject(x, y, z)
    assert p.shape == (50, 3) and np.allclose(p[:, 2], z)
    assert np.allclose(camera.project(p), np.stack([x, y], axis=1), atol=1e-9)
    q = rng.uniform([-0.5, -0.5, 0.3], [0.5, 0.5, 2.0], (20, 3))
    uv = camera.project(q)
    assert np.allclose(camera.deproject(uv[:, 0], uv[:, 1], q[:, 2]), q, atol=1e-12)


def test_principal_point_and_a_known_ray():
    assert np.allclose(K_ODD.deproject(K_ODD.cx, K_ODD.cy, 0.7), [0.0, 0.0, 0.7])
    # fx pixels right of the centre at depth 1 is 1 m right (45 deg); fy pixels down is 1 m down (+y).
    assert np.allclose(K_ODD.deproject(K_ODD.cx + K_ODD.fx, K_ODD.cy, 1.0), [1.0, 0.0, 1.0])
    assert np.allclose(K_ODD.deproject(K_ODD.cx, K_ODD.cy + K_ODD.fy, 2.0), [0.0, 2.0, 2.0])
    assert np.allclose(K.matrix, [[615, 0, 320], [0, 615, 240], [0, 0, 1]])
    assert CameraIntrinsics.from_matrix(K_ODD.matrix.ravel()) == K_ODD


def test_bad_depth_and_intrinsics_raise():
    with pytest.raises(ValueError, match="depth must be finite and positive"):
        K.deproject(320, 240, 0.0)
    with pytest.raises(ValueError, match="depth must be finite and positive"):
        K.project([0.1, 0.0, -1.0])
    with pytest.raises(ValueError, match="focal lengths must be positive"):
        CameraIntrinsics(0.0, 615, 320, 240)


def test_warped_intrinsics_match_warped_pixels():
    s = 128 / 300  # a 300 px crop at (170, 90) resized to 128 px, pixel centre to pixel centre
    A = np.array([[s, 0, -(170 + 0.5) * s + 0.5], [0, s, -(90 + 0.5) * s + 0.5], [0, 0, 1]])
    small = K.warped(A, 128, 128)
    p = np.array([[0.05, -0.02, 0.6], [-0.1, 0.08, 0.9]])
    full = K.project(p)
    assert np.allclose(small.project(p), (A @ np.c_[full, np.ones(2)].T).T[:, :2])
    with pytest.raises(ValueError, match="scale-and-shift"):
        K.warped(cv2.getRotationMatrix2D((0, 0), 30, 1.0).tolist() + [[0, 0, 1]])


def test_grasp_width_in_metres():
    # 61.5 px horizontal at 0.5 m with fx = 615: 61.5 * 0.5 / 615 = 0.05 m.
    g = grasp_pose_in_camera(Grasp(320, 240, 0.0, 61.5, 20, quality=0.9), 0.5, K)
    assert g.width == pytest.approx(0.05, abs=1e-12) and g.quality == pytest.approx(0.9)
    assert np.allclose(g.pose[:3, 3], [0, 0, 0.5])
    # vertical (angle pi/2, wrapped to -pi/2) uses fy
    v = grasp_pose_in_camera(Grasp(300, 200, np.pi / 2, 65.0, 20), 0.8, K_ODD)
    assert v.width == pytest.approx(65.0 * 0.8 / 650.0, rel=1e-12)
    # any angle: the distance between the deprojected jaw centres (rectangle edge midpoints) at that depth
    for angle in np.radians([-80.0, -30.0, 10.0, 45.0, 70.0]):
        grasp = Grasp(350, 260, angle, 80.0, 25)
        r = grasp.to_rectangle()
        jaws = np.stack([(r[0] + r[3]) / 2, (r[1] + r[2]) / 2])
        p = K_ODD.deproject(jaws[:, 0], jaws[:, 1], 0.6)
        assert grasp_pose_in_camera(grasp, 0.6, K_ODD).width == pytest.approx(np.linalg.norm(p[1] - p[0]), rel=1e-12)


def test_grasp_frame_follows_the_image_angle_convention():
    # angle 0 closes along image x -> camera +x; approach is camera +z
    R0 = grasp_pose_in_camera(Grasp(320, 240, 0.0, 50, 20), 0.5, K).pose[:3, :3]
    assert np.allclose(R0, np.eye(3))
    # 45 deg anti-clockwise on screen closes towards image up-right: camera +x and -y (y points down)
    R45 = grasp_pose_in_camera(Grasp(320, 240, np.pi / 4, 50, 20), 0.5, K).pose[:3, :3]
    assert np.allclose(R45[:, 0], [np.sqrt(0.5), -np.sqrt(0.5), 0]) and np.allclose(R45[:, 2], [0, 0, 1])
    # for any angle, Grasp.to_rectangle's p0 -> p1 (closing) deprojects onto the x axis, p1 -> p2 (jaw) onto
    # y (exactly when fx == fy; with fx != fy the image rectangle is not a rectangle in space, the jaw side
    # then only points the same way as y)
    for camera in (K, K_ODD):
        for angle in np.radians([-90.0, -60.0, -5.0, 20.0, 89.0]):
            grasp = Grasp(280, 210, angle, 70.0, 30.0)
            r = grasp.to_rectangle()
            pts = camera.deproject(r[:, 0], r[:, 1], 0.5)
            R = grasp_pose_in_camera(grasp, 0.5, camera).pose[:3, :3]
            closing, jaw = pts[1] - pts[0], pts[2] - pts[1]
            assert np.allclose(np.cross(closing / np.linalg.norm(closing), R[:, 0]), 0, atol=1e-12)
            assert closing @ R[:, 0] > 0 and jaw @ R[:, 1] > 0 and abs(R[2, 0]) < 1e-15
            if camera is K:
                assert np.allclose(np.cross(jaw / np.linalg.norm(jaw), R[:, 1]), 0, atol=1e-12)
                assert np.allclose(R[:, 0], [np.cos(grasp.angle), -np.sin(grasp.angle), 0])
            assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_grasp_off_centre_and_depth_offset():
    g = Grasp(420, 140, 0.3, 40, 20)
    cg = grasp_pose_in_camera(g, 0.75, K)
    assert np.allclose(K.project(cg.pose[:3, 3]), [420, 140]) and cg.pose[2, 3] == pytest.approx(0.75)
    deeper = grasp_pose_in_camera(g, 0.75, K, depth_offset=0.02)
    assert deeper.pose[2, 3] == pytest.approx(0.77) and np.allclose(K.project(deeper.pose[:3, 3]), [420, 140])


def test_depth_at_ignores_holes():
    d = np.full((48, 64), 0.6)
    d[20:23, 30:33] = 0.0
    d[21, 31] = np.nan
    d[22, 32] = 0.62
    assert depth_at(d, 31, 21, radius=1) == pytest.approx(0.62)
    assert depth_at(d, 31, 21, radius=2) == pytest.approx(0.6)
    d[:] = 0
    with pytest.raises(ValueError, match="no valid depth"):
        depth_at(d, 10, 10)


def test_quaternion_rotation_consistency():
    assert np.allclose(matrix_to_quaternion(Rotation.from_euler("z", 90, degrees=True).as_matrix()),
                       [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    rng = np.random.default_rng(1)
    for R in Rotation.random(30, random_state=2).as_matrix():
        q = matrix_to_quaternion(R)
        assert q[3] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
        assert np.allclose(quaternion_to_matrix(q), R, atol=1e-12)
        assert np.allclose(quaternion_to_matrix(-q), R, atol=1e-12)  # q and -q are the same rotation
        v = rng.normal(size=3)  # q v q* == R v (Hamilton product, scalar last)
        x, y, z, w = q
        qv = np.cross(q[:3], v)
        assert np.allclose(v + 2 * w * qv + 2 * np.cross(q[:3], qv), R @ v)
    with pytest.raises(ValueError, match="norm"):
        quaternion_to_matrix([0, 0, 0, 2.0])


# ---------------------------------------------------------------------------------------- hand-eye


def _errors(method, pairs="all"):
    out = []
    for seed in SEEDS:
        p = synthetic_poses(N_POSES, seed)
        X = (calibrate_hand_eye(list(p.end_poses), list(p.marker_poses), pairs=pairs) if method == "ours"
             else opencv_hand_eye(p.end_poses, p.marker_poses, method))
        out.append(transform_error(X, p.T_end_cam))
    return np.array(out)


def test_hand_eye_exact_without_noise():
    p = synthetic_poses(8, 3, rotation_noise_deg=0.0, translation_noise_mm=0.0)
    for pairs in ("all", "consecutive"):
        X = calibrate_hand_eye(list(p.end_poses), list(p.marker_poses), pairs=pairs)
        assert np.allclose(X, p.T_end_cam, atol=1e-10)
        res = hand_eye_residuals(p.end_poses, p.marker_poses, X, pairs=pairs)
        assert res.rotation_deg.max() < 1e-7 and res.translation_mm.max() < 1e-7
    assert len(hand_eye_residuals(p.end_poses, p.marker_poses, X).pairs) == 8 * 7 // 2


def test_hand_eye_within_0p1_deg_and_1_mm_at_moderate_noise():
    assert (MODERATE_ROTATION_NOISE_DEG, MODERATE_TRANSLATION_NOISE_MM) == (0.05, 0.3)
    e = _errors("ours")
    assert e[:, 0].max() <= 0.1, e
    assert e[:, 1].max() <= 1.0, e
    assert e[:, 0].mean() < 0.06 and e[:, 1].mean() < 0.6  # means over these 10 seeds: 0.031 deg, 0.31 mm


def _cv2_hand_eye(poses: PoseSet, method: int) -> np.ndarray:
    """cv2.calibrateHandEye called here, not through jaxgrasp.robot: gripper2base = T_base_end, target2cam =
    T_cam_marker, and it returns cam2gripper = T_end_cam."""
    R, t = cv2.calibrateHandEye([e[:3, :3] for e in poses.end_poses], [e[:3, 3] for e in poses.end_poses],
                                [m[:3, :3] for m in poses.marker_poses], [m[:3, 3] for m in poses.marker_poses],
                                method=method)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, t.reshape(3)
    return X


def _error_vs_truth(X, truth) -> tuple[float, float]:
    """(rotation deg, translation mm), computed here rather than by jaxgrasp.robot.transform_error."""
    deg = np.degrees(Rotation.from_matrix(X[:3, :3] @ truth[:3, :3].T).magnitude())
    return float(deg), 1000.0 * float(np.linalg.norm(X[:3, 3] - truth[:3, 3]))


@pytest.mark.parametrize("noise", [(MODERATE_ROTATION_NOISE_DEG, MODERATE_TRANSLATION_NOISE_MM), (0.3, 2.0)],
                         ids=["moderate", "high"])
def test_hand_eye_no_worse_than_opencv_park(noise):
    """Our Park-Martin solve (numpy, jaxgrasp.robot.handeye: no OpenCV inside) against cv2.calibrateHandEye
    PARK and TSAI on the same noisy poses, both scored against the known mount, seed by seed."""
    ours, park, tsai = [], [], []
    for seed in range(6):
        p = synthetic_poses(N_POSES, seed, rotation_noise_deg=noise[0], translation_noise_mm=noise[1])
        ours.append(_error_vs_truth(calibrate_hand_eye(list(p.end_poses), list(p.marker_poses)), p.T_end_cam))
        park.append(_error_vs_truth(_cv2_hand_eye(p, cv2.CALIB_HAND_EYE_PARK), p.T_end_cam))
        tsai.append(_error_vs_truth(_cv2_hand_eye(p, cv2.CALIB_HAND_EYE_TSAI), p.T_end_cam))
    ours, park, tsai = np.array(ours), np.array(park), np.array(tsai)
    assert park[:, 0].min() > 0.005 and park[:, 1].min() > 0.01  # the noise is felt: no tie at zero
    # seed by seed no worse than OpenCV's PARK, to 1% (the same method: they agree to float precision)
    assert np.all(ours <= 1.01 * park + 1e-9), (ours, park)
    assert np.all(ours.mean(axis=0) <= 1.1 * tsai.mean(axis=0)), (ours.mean(axis=0), tsai.mean(axis=0))
    # the library's own cv2 wrapper (train.calibrate's comparison table) is that same cv2 call
    assert np.allclose(opencv_hand_eye(p.end_poses, p.marker_poses, "park"), _cv2_hand_eye(p, cv2.CALIB_HAND_EYE_PARK),
                       atol=1e-12)


def test_residuals_grow_with_a_wrong_transform():
    p = synthetic_poses(N_POSES, 4)
    X = calibrate_hand_eye(list(p.end_poses), list(p.marker_poses))
    good = hand_eye_residuals(p.end_poses, p.marker_poses, X).summary()
    wrong = X @ make_transform(Rotation.from_euler("x", 1.0, degrees=True).as_matrix(), [0.005, 0, 0])
    bad = hand_eye_residuals(p.end_poses, p.marker_poses, wrong).summary()
    assert bad["rotation_deg"]["rms"] > 3 * good["rotation_deg"]["rms"]
    assert bad["translation_mm"]["rms"] > 3 * good["translation_mm"]["rms"]
    assert good["pairs"] == N_POSES * (N_POSES - 1) // 2


def _single_axis_poses(n=6):
    """Poses whose end effector only ever turns about its own z axis (a common mistake: wrist-only motion)."""
    X, W = synthetic_poses(1, 0).T_end_cam, synthetic_poses(1, 0).T_base_marker
    E = [make_transform(Rotation.from_euler("z", 25 * i, degrees=True).as_matrix(), [0.4 + 0.02 * i, 0.01 * i, 0.45])
         for i in range(n)]
    return E, [invert(X) @ invert(e) @ W for e in E]


def test_degenerate_input_raises_with_the_reason():
    p = synthetic_poses(6, 0)
    E, M = list(p.end_poses), list(p.marker_poses)
    with pytest.raises(HandEyeError, match="at least 3 poses"):
        calibrate_hand_eye(E[:2], M[:2])
    with pytest.raises(HandEyeError, match="6 poses but marker_poses has 5"):
        calibrate_hand_eye(E, M[:5])
    with pytest.raises(HandEyeError, match="about one axis"):
        calibrate_hand_eye(*_single_axis_poses())
    still = [make_transform(np.eye(3), [0.4 + 0.03 * i, 0.02 * i, 0.5]) for i in range(5)]
    with pytest.raises(HandEyeError, match="barely rotates"):
        calibrate_hand_eye(still, [invert(e) for e in still])
    with pytest.raises(ValueError, match=r"end_poses\[2\]: expected a 4x4"):
        calibrate_hand_eye(E[:2] + [E[2][:3]] + E[3:], M)
    with pytest.raises(ValueError, match=r"marker_poses\[1\]: expected a 4x4"):
        calibrate_hand_eye(E, [M[0], M[1][:3, :3]] + M[2:])
    scaled = E[1].copy()
    scaled[:3, :3] *= 1.1
    with pytest.raises(ValueError, match=r"end_poses\[1\]: rotation part is not orthonormal"):
        calibrate_hand_eye(E[:1] + [scaled] + E[2:], M)
    mirrored = M[3] @ np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match=r"marker_poses\[3\]: rotation part has determinant -1"):
        calibrate_hand_eye(E, M[:3] + [mirrored] + M[4:])
    projective = E[0].copy()
    projective[3, 0] = 0.2
    with pytest.raises(ValueError, match=r"end_poses\[0\]: last row"):
        calibrate_hand_eye([projective] + E[1:], M)
    with pytest.raises(HandEyeError, match="list of 4x4"):
        calibrate_hand_eye(np.eye(4), np.eye(4))


# ------------------------------------------------------------------------------------------- chain


def test_chain_with_identity_transforms_is_the_camera_pose():
    cg = grasp_pose_in_camera(Grasp(400, 180, 0.4, 60, 20, quality=0.7), 0.55, K)
    g = grasp_in_base(np.eye(4), np.eye(4), cg)
    assert np.allclose(g.matrix, cg.pose) and g.width == cg.width and g.quality == pytest.approx(0.7)
    assert np.allclose(quaternion_to_matrix(g.quaternion), g.rotation) and g.quaternion[3] >= 0
    f = g.ros_fields()
    assert set(f["pose"]["orientation"]) == set("xyzw") and f["width"] == pytest.approx(g.width)
    assert np.allclose([f["approach"][k] for k in "xyz"], cg.pose[:3, 2])


def test_chain_puts_a_seen_point_where_it_is_in_the_base_frame():
    p = synthetic_poses(3, 5, rotation_noise_deg=0.0, translation_noise_mm=0.0)
    T_base_end, T_end_cam = p.end_poses[1], p.T_end_cam
    target = np.array([0.56, 0.04, 0.03])  # a point on an object near the board, in the base frame
    in_cam = invert(T_base_end @ T_end_cam) @ np.r_[target, 1.0]
    x, y = K.project(in_cam[:3])
    g = pixel_grasp_in_base(Grasp(x, y, 0.2, 50, 20, quality=0.5), in_cam[2], K, T_base_end, T_end_cam)
    assert np.allclose(g.position, target, atol=1e-12)
    assert np.allclose(g.approach, (T_base_end @ T_end_cam)[:3, 2])  # the camera's optical axis
    off = pixel_grasp_in_base(Grasp(x, y, 0.2, 50, 20), in_cam[2], K, T_base_end, T_end_cam, tool_offset=0.1)
    assert np.allclose(off.position, target - 0.1 * g.approach) and np.allclose(off.rotation, g.rotation)
    with pytest.raises(ValueError, match="T_end_cam: expected a 4x4"):
        grasp_in_base(T_base_end, np.eye(3), CameraGrasp(np.eye(4), 0.05))


# ------------------------------------------------------------------------------------ train.calibrate


def test_calibrate_entry_point_on_json_files(tmp_path, capsys):
    from train import calibrate

    poses = synthetic_poses(15, 7)
    matrix_file = save_poses(tmp_path / "poses.json", PoseSet(poses.end_poses, poses.marker_poses), "matrix")
    quat_file = save_poses(tmp_path / "poses_q.json", poses, "quaternion")
    assert isinstance(json.loads(matrix_file.read_text()), list)  # the plain list form
    back = load_poses(quat_file)  # position + quaternion round trip
    assert np.allclose(back.end_poses, poses.end_poses, atol=1e-12)
    assert np.allclose(back.marker_poses, poses.marker_poses, atol=1e-12)
    assert np.allclose(back.T_end_cam, poses.T_end_cam, atol=1e-12)

    r1 = calibrate.main(["--poses", str(matrix_file), "--out", str(tmp_path / "out.json")])
    text = capsys.readouterr().out
    assert "translation mm" in text and "rms" in text and str(tmp_path / "out.json") in text
    r2 = calibrate.main(["--poses", str(quat_file)])
    assert "error against the truth" in capsys.readouterr().out
    assert np.allclose(r1.T_end_cam, r2.T_end_cam, atol=1e-9)
    assert r2.error[0] <= 0.1 and r2.error[1] <= 1.0
    out = json.loads((tmp_path / "out.json").read_text())
    assert np.allclose(out["T_end_cam"], r1.T_end_cam)
    assert len(out["per_pair"]) == 15 * 14 // 2 and out["residuals"]["translation_mm"]["rms"] > 0
    assert (tmp_path / "poses_q_hand_eye.json").is_file()


def test_calibrate_demo_without_pose_file(tmp_path, capsys):
    from train import calibrate

    report = calibrate.main(["--demo-dir", str(tmp_path)])
    text = capsys.readouterr().out
    assert "synthetic" in text and str(tmp_path / "hand_eye_demo_poses.json") in text
    assert (tmp_path / "hand_eye_demo_result.json").is_file()
    assert report.error[0] <= 0.1 and report.error[1] <= 1.0


def test_bad_pose_file_names_the_entry(tmp_path):
    from jaxgrasp.robot.calibration import calibrate_file

    entries = [{"end": np.eye(4).tolist(), "marker": {"position": [0, 0, 0.5], "quaternion": [0, 0, 0, 1]}}] * 3
    entries[2] = {"end": np.eye(4).tolist(), "marker": {"position": [0, 0, 0.5], "quaternion": [1, 1, 0, 1]}}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(entries))
    with pytest.raises(ValueError, match=r"bad.json: entry 2 'marker'.quaternion: norm"):
        calibrate_file(path, tmp_path / "out.json")
    path.write_text(json.dumps([{"end": np.eye(4).tolist()}]))
    with pytest.raises(ValueError, match="entry 0 must be an object with 'end' and 'marker'"):
        load_poses(path)


def _write_text(path, text):
    path.write_text(text)
    return path


def _write_pose_file(path, poses) -> pathlib.Path:
    path.write_text(json.dumps([{"end": e.tolist(), "marker": m.tolist()} for e, m in poses]))
    return path


def _nan_poses(path):
    entries = [{"end": e.tolist(), "marker": m.tolist()} for e, m in _six_poses()]
    entries[2]["end"][0][3] = float("nan")  # json writes NaN, which json (and so the reader) reads back
    path.write_text(json.dumps(entries))
    return path


def _six_poses():
    p = synthetic_poses(6, 0)
    return list(zip(p.end_poses, p.marker_poses))


# case -> (the argv, given the folder, what the one error line says; {file} is the pose file)
BAD_CALIBRATE_INPUT = {
    "missing pose file": (lambda d: ["--poses", str(d / "missing.json")], "--poses {file}: no such file"),
    "not JSON": (lambda d: ["--poses", str(_write_text(d / "bad.json", "[{'end': "))], "{file}: not valid JSON"),
    "NaN pose": (lambda d: ["--poses", str(_nan_poses(d / "nan.json"))],
                 "{file}: entry 2 'end': contains NaN or infinite entries"),
    "all poses the same": (lambda d: ["--poses", str(_write_pose_file(d / "same.json", _six_poses()[:1] * 6))],
                           "{file}: the end effector barely rotates"),
    "too few poses": (lambda d: ["--poses", str(_write_pose_file(d / "few.json", _six_poses()[:2]))],
                      "{file}: hand-eye calibration needs at least 3 poses"),
    "bad --pairs": (lambda d: ["--pairs", "nope"], "argument --pairs: invalid choice: 'nope'"),
    "unknown flag": (lambda d: ["--bogus", "1"], "unrecognized arguments: --bogus 1"),
    "--num-poses 2": (lambda d: ["--num-poses", "2", "--demo-dir", str(d)], "--num-poses 2: hand-eye calibration"),
}


@pytest.mark.parametrize("case", BAD_CALIBRATE_INPUT)
def test_a_bad_calibrate_input_is_one_line_naming_it(case, tmp_path, capsys):
    from jaxgrasp.errors import run_main
    from train import calibrate

    make_argv, expected = BAD_CALIBRATE_INPUT[case]
    argv = make_argv(tmp_path)
    with pytest.raises(SystemExit) as stopped:
        run_main(calibrate.main, argv)
    err = capsys.readouterr().err
    assert stopped.value.code == 2, err
    lines = err.strip().splitlines()
    (line,) = [x for x in lines if "error:" in x]  # the one error line ...
    file = argv[argv.index("--poses") + 1] if "--poses" in argv else None
    assert expected.format(file=file) in line, err  # ... names the file or flag and what is wrong
    # argparse's errors come after its usage, which is one line here; nothing else, no traceback
    assert "Traceback" not in err and len(lines) <= 2, err
    assert not list(tmp_path.glob("*_hand_eye.json")) and not (tmp_path / "hand_eye_demo_result.json").exists()


def test_calibrate_command_line_errors_go_through_run_main(tmp_path):
    """`python -m train.calibrate` itself: a not-JSON pose file, one line and exit code 2."""
    bad = _write_text(tmp_path / "bad.json", "not json")
    proc = subprocess.run([sys.executable, "-m", "train.calibrate", "--poses", str(bad)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert f"error: {bad}: not valid JSON" in proc.stderr and "Traceback" not in proc.stderr
