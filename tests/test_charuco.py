"""Calibration from images, both mounts: ChArUco boards rendered here at known poses (a warp of OpenCV's own
board image into a 640x480 pinhole camera), found again with OpenCV's aruco module, and solved eye-in-hand
and eye-to-hand by `train.calibrate --images`; against the truth and against OpenCV's own solvers called
directly; and the errors a user meets (no board, wrong board, poses that turn about one axis only).

Measured on these renders (blur 0.5 px, noise 1.5 grey levels; 24 corners each, 0.02-0.07 px reprojection
rms): one board pose is 0.04 deg / 0.11 mm off on average (0.12 deg / 0.44 mm at worst over 15 views).
12 views give the mount 0.032 deg / 0.21 mm from the truth on average, 0.051 deg / 0.45 mm at worst (10
seeds, either mount: after the reduction the two are one problem, so the same views give the same error);
ours equals cv2.calibrateHandEye PARK to 1e-9; cv2.calibrateRobotWorldHandEye SHAH is 0.0007 deg / 0.1-0.15
mm from ours on average, 0.0013 deg / 0.28 mm at worst. The tests allow 0.1 deg and 1 mm against the truth,
0.01 deg and 1 mm against SHAH.
"""

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxgrasp.robot import REALSENSE_D435_640X480 as K
from jaxgrasp.robot import CameraIntrinsics, HandEyeError, invert, make_transform, transform_error
from jaxgrasp.robot.calibration import calibrate_images, save_image_poses, write_image_demo
from jaxgrasp.robot.charuco import BoardNotFoundError, BoardSpec, detect_board, read_intrinsics, render_view
from jaxgrasp.robot.synthetic import DEFAULT_T_BASE_CAM, board_views

BOARD = "charuco:7,5,0.03,0.022,DICT_5X5_100"
SPEC = BoardSpec.parse(BOARD)
SEEDS = {"eye-in-hand": 1, "eye-to-hand": 2}


def test_board_spec_parses_and_refuses_what_it_cannot_be():
    assert SPEC == BoardSpec(7, 5, 0.03, 0.022, "DICT_5X5_100") and str(SPEC) == BOARD
    assert BoardSpec.parse("charuco:5,7,0.04,0.03,4x4_50,legacy").legacy
    assert BoardSpec.parse("charuco:5,7,0.04,0.03,dict_4x4_50").dictionary == "DICT_4X4_50"
    assert BoardSpec.parse("ChArUco: 5, 7, 0.04, 0.03, DICT_APRILTAG_36h11").dictionary == "DICT_APRILTAG_36H11"
    for text, match in [("aruco:7,5,0.03,0.022,DICT_5X5_100", "expected charuco:"),
                        ("charuco:7,5,0.03,DICT_5X5_100", "expected 5 fields"),
                        ("charuco:7,5,0.03,0.03,DICT_5X5_100", "smaller than the square"),
                        ("charuco:7,5,30,22,DICT_5X5_100", "in metres"),
                        ("charuco:7,5,0.03,0.022,DICT_9X9_1", "unknown ArUco dictionary"),
                        ("charuco:12,12,0.03,0.022,DICT_4X4_50", "need 72 markers"),
                        ("charuco:7.5,5,0.03,0.022,DICT_5X5_100", "integers")]:
        with pytest.raises(ValueError, match=match):
            BoardSpec.parse(text)


def test_board_pose_from_a_rendered_image():
    for i, view in enumerate(board_views(4, 0, SPEC.size_m)):
        found = detect_board(render_view(SPEC, K, view, rng=np.random.default_rng(i)), SPEC, K)
        deg, mm = transform_error(found.T_cam_board, view)
        assert deg < 0.25 and mm < 1.0 and found.corners == 24 and found.reprojection_px < 0.2, (i, deg, mm)


def _opencv_directly(end, marker, setup):
    """The mount from cv2's two solvers, called here (not through jaxgrasp) with each mount's standard inputs."""
    E = [np.asarray(e) for e in end]
    E_for = E if setup == "eye-in-hand" else [invert(e) for e in E]  # eye-to-hand: base -> gripper poses
    R, t = cv2.calibrateHandEye([e[:3, :3] for e in E_for], [e[:3, 3] for e in E_for],
                                [m[:3, :3] for m in marker], [m[:3, 3] for m in marker], method=cv2.CALIB_HAND_EYE_PARK)
    park = make_transform(R, t.reshape(3))
    B = [invert(e) for e in E] if setup == "eye-in-hand" else E  # B: base -> gripper (eye-to-hand: swapped)
    _, _, R_z, t_z = cv2.calibrateRobotWorldHandEye([m[:3, :3] for m in marker], [m[:3, 3:] for m in marker],
                                                    [b[:3, :3] for b in B], [b[:3, 3:] for b in B])
    return park, invert(make_transform(R_z, t_z.reshape(3)))  # Z = T_cam_end (or T_cam_base)


@pytest.mark.parametrize("setup", ["eye-in-hand", "eye-to-hand"])
def test_calibration_from_images_recovers_the_mount(setup, tmp_path, capsys):
    from train import calibrate

    folder = write_image_demo(tmp_path / "images", setup=setup, num_poses=12, seed=SEEDS[setup], board=BOARD)
    truth = json.loads((folder / "poses.json").read_text())["truth"]
    poses = json.loads((folder / "poses.json").read_text())
    stripped = {"poses": poses["poses"]}  # what a user has: no truth, no setup in the file
    (folder / "user_poses.json").write_text(json.dumps(stripped))
    report = calibrate.main(["--images", str(folder), "--poses", str(folder / "user_poses.json"), "--board", BOARD,
                             "--intrinsics", str(folder / "intrinsics.json"), "--setup", setup,
                             "--out", str(tmp_path / "result.json")])
    text = capsys.readouterr().out
    name = "T_end_cam" if setup == "eye-in-hand" else "T_base_cam"
    assert f"{name} (camera pose in the" in text and "board found in 12 images" in text
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["setup"] == setup and np.allclose(result[name], report.transform) and len(result["images"]) == 12
    assert len(result["per_pair"]) == 66 and result["residuals"]["translation_mm"]["max"] < 2.0

    from jaxgrasp.robot.transforms import pose_from_json

    T_true = pose_from_json(truth)
    deg, mm = transform_error(report.transform, T_true)
    assert deg <= 0.1 and mm <= 1.0, (deg, mm)
    # The same inputs to OpenCV: the board poses found (in the result file), the robot poses of the file.
    from jaxgrasp.robot.calibration import load_image_poses

    names, end, _, _ = load_image_poses(folder / "user_poses.json")
    assert [im["image"] for im in result["images"]] == names
    marker = [np.array(im["T_cam_board"]) for im in result["images"]]
    park, shah = _opencv_directly(end, marker, setup)
    assert np.allclose(park, report.transform, atol=1e-9)  # the same estimator: the same answer
    deg, mm = transform_error(shah, report.transform)
    assert deg <= 0.01 and mm <= 1.0, (deg, mm)
    assert transform_error(shah, T_true)[0] <= 0.1 and transform_error(shah, T_true)[1] <= 1.0
    ours_vs_shah = report.opencv["cv2.calibrateRobotWorldHandEye SHAH"]["vs_ours"]
    assert ours_vs_shah == pytest.approx(transform_error(shah, report.transform), abs=1e-9)


def test_an_image_without_the_board_is_named(tmp_path):
    folder = write_image_demo(tmp_path, setup="eye-to-hand", num_poses=6, seed=3, board=BOARD)
    cv2.imwrite(str(folder / "pose_02.png"), np.full((480, 640), 200, np.uint8))  # the board out of view
    with pytest.raises(BoardNotFoundError, match=r"1 of 6 images:\n.*pose_02.png: no ArUco marker of DICT_5X5_100"):
        calibrate_images(folder, folder / "poses.json", SPEC, K)
    report = calibrate_images(folder, folder / "poses.json", SPEC, K, skip_undetected=True)
    assert report.num_poses == 5 and list(report.skipped) == ["pose_02.png"]
    assert "left out (--skip-undetected)" in report.text() and report.setup == "eye-to-hand"  # the file's setup
    with pytest.raises(BoardNotFoundError, match="6 of 6 images"):  # the wrong dictionary on the command line
        calibrate_images(folder, folder / "poses.json", BoardSpec.parse("charuco:7,5,0.03,0.022,DICT_4X4_50"), K)
    with pytest.raises(BoardNotFoundError, match="intrinsics are for 1280x720"):
        detect_board(cv2.imread(str(folder / "pose_00.png"), cv2.IMREAD_GRAYSCALE), SPEC,
                     CameraIntrinsics(900, 900, 640, 360, 1280, 720), name="pose_00.png")
    (folder / "pose_04.png").unlink()
    with pytest.raises(BoardNotFoundError, match="pose_04.png: no such image"):
        calibrate_images(folder, folder / "poses.json", SPEC, K)
    with pytest.raises(ValueError, match="--setup eye-in-hand, but .* eye-to-hand"):
        calibrate_images(folder, folder / "poses.json", SPEC, K, setup="eye-in-hand", skip_undetected=True)


def test_wrist_only_motion_is_refused_with_the_reason(tmp_path):
    """Eye-to-hand poses that only spin the board about its own normal (the gripper turned about one axis)
    cannot fix the camera's offset along that axis."""
    centre = np.r_[np.array(SPEC.size_m) / 2, 0.0]
    T_end_board = make_transform(np.eye(3), [-centre[0], -centre[1], 0.03])  # board centred on the flange axis
    views = [make_transform(R, np.array([0.0, 0.0, 0.45]) - R @ centre)
             for R in Rotation.from_euler("z", [[-40], [-20], [0], [20], [40]], degrees=True).as_matrix()]
    end = [DEFAULT_T_BASE_CAM @ v @ invert(T_end_board) for v in views]
    names = []
    for i, view in enumerate(views):
        names.append(f"wrist_{i}.png")
        cv2.imwrite(str(tmp_path / names[-1]), render_view(SPEC, K, view, rng=np.random.default_rng(i)))
    save_image_poses(tmp_path / "poses.json", names, end, setup="eye-to-hand")
    with pytest.raises(HandEyeError, match="about one axis .* in the robot base frame"):
        calibrate_images(tmp_path, tmp_path / "poses.json", SPEC, K)


def test_command_line_errors(tmp_path, capsys):
    from train import calibrate

    with pytest.raises(SystemExit):
        calibrate.main(["--images", str(tmp_path)])
    assert "--images needs --board" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        calibrate.main(["--images", str(tmp_path), "--board", BOARD])
    assert "poses.json: no such file" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        calibrate.main(["--images", str(tmp_path), "--board", "charuco:7,5"])
    assert "expected 5 fields" in capsys.readouterr().err
    (tmp_path / "poses.json").write_text(json.dumps([{"image": "a.png", "end": np.eye(4).tolist(),
                                                      "marker": np.eye(4).tolist()}]))
    with pytest.raises(ValueError, match="both 'image' and 'marker'"):
        calibrate.main(["--images", str(tmp_path), "--board", BOARD])
    (tmp_path / "poses.json").write_text(json.dumps([{"image": "a.png", "end": np.eye(4).tolist()}]))
    with pytest.raises(ValueError, match="image pose file; give the images with --images"):
        calibrate.main(["--poses", str(tmp_path / "poses.json")])


def test_intrinsics_files_in_the_usual_forms(tmp_path):
    forms = {"plain": {"fx": 600, "fy": 610, "cx": 319.5, "cy": 239.5, "width": 640, "height": 480,
                       "distortion": [0.1, -0.2, 0.0, 0.0, 0.05]},
             "camera_info": {"k": [600, 0, 319.5, 0, 610, 239.5, 0, 0, 1], "d": [0.1, -0.2, 0.0, 0.0, 0.05],
                             "width": 640, "height": 480},
             "opencv": {"camera_matrix": {"rows": 3, "cols": 3, "data": [600, 0, 319.5, 0, 610, 239.5, 0, 0, 1]},
                        "distortion_coefficients": {"data": [0.1, -0.2, 0.0, 0.0, 0.05]},
                        "image_width": 640, "image_height": 480}}
    for name, data in forms.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(data))
        intrinsics, dist = read_intrinsics(tmp_path / f"{name}.json")
        assert intrinsics == CameraIntrinsics(600, 610, 319.5, 239.5, 640, 480), name
        assert np.allclose(dist, [0.1, -0.2, 0.0, 0.0, 0.05]), name
    (tmp_path / "bad.json").write_text(json.dumps({"focal": 600}))
    with pytest.raises(ValueError, match="bad.json: found none of fx/fy/cx/cy"):
        read_intrinsics(tmp_path / "bad.json")


def test_eye_to_hand_from_a_marker_pose_file(tmp_path, capsys):
    """The --poses JSON (end and marker poses, as before) with --setup eye-to-hand, at the moderate marker noise
    of jaxgrasp.robot.synthetic (0.05 deg, 0.3 mm per axis): over 10 seeds of 20 poses 0.04 deg / 0.37 mm on
    average, 0.08 deg / 0.79 mm at worst (the same as eye-in-hand: after the reduction the two are one
    problem); allowed 0.1 deg and 1.5 mm."""
    from jaxgrasp.robot.calibration import save_poses
    from jaxgrasp.robot.synthetic import _perturb, mount_poses

    exact = mount_poses(board_views(20, 4, SPEC.size_m), "eye-to-hand")
    rng = np.random.default_rng(0)
    noisy = type(exact)(exact.end_poses, np.stack([_perturb(m, rng, 0.05, 0.3) for m in exact.marker_poses]),
                        exact.truth, exact.board, "eye-to-hand")
    path = save_poses(tmp_path / "poses.json", noisy)
    from train import calibrate

    report = calibrate.main(["--poses", str(path), "--setup", "eye-to-hand"])
    assert "T_base_cam (camera pose in the robot base frame" in capsys.readouterr().out
    assert report.error[0] <= 0.1 and report.error[1] <= 1.5 and np.allclose(report.T_base_cam, report.transform)
    with pytest.raises(AttributeError, match="finds T_base_cam, not T_end_cam"):
        _ = report.T_end_cam
    wrong = calibrate.main(["--poses", str(path)])  # the same file read as eye-in-hand: far off, and it shows
    assert wrong.residuals.summary()["translation_mm"]["rms"] > 20 * report.residuals.summary()["translation_mm"]["rms"]
