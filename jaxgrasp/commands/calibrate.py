"""Hand-eye calibration, both mounts: `python -m train.calibrate --images DIR --board charuco:... [--setup ...]`
or `python -m train.calibrate --poses poses.json`.

Eye-in-hand (--setup eye-in-hand, the default): the camera rides on the end effector and the board lies
still on the table; finds T_end_cam, the camera's pose in the end-effector (flange) frame. Eye-to-hand
(--setup eye-to-hand): the camera stands fixed over the table and the board rides on the gripper; finds
T_base_cam, the camera's pose in the robot base frame. Either way: N >= 3 robot poses (10-20 advised,
tilted 10-35 deg about different axes), per-pair residuals of A X = X B (rotation deg, translation mm), and
the same solve by OpenCV (cv2.calibrateHandEye, cv2.calibrateRobotWorldHandEye) for comparison. Method:
Park-Martin rotation over all pose pairs, translation by QR least squares (jaxgrasp.robot.handeye).

From images (--images DIR): camera images of a ChArUco board, and the robot pose each was taken at in
DIR/poses.json (or --poses FILE):

  {"setup": "eye-to-hand",                                   (optional)
   "poses": [ {"image": "pose_00.png", "end": T_base_end}, ... ]}

The board is --board charuco:SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M,DICT (e.g. charuco:7,5,0.03,0.022,
DICT_5X5_100; sizes in metres, as printed; append ',legacy' for boards from OpenCV before 4.6), found with
OpenCV's aruco module, its pose by solvePnP with --intrinsics FILE.json ({"fx", "fy", "cx", "cy", "width",
"height", "distortion"}, or a CameraInfo's "K"/"D", or OpenCV's "camera_matrix"/"dist_coeffs"; without it
the typical RealSense D435 640x480 values, which are not your camera's). An image without a usable board is
an error naming it (--skip-undetected leaves such images out instead).

From marker poses (--poses FILE without --images; metres), a list with one entry per robot pose:

  [ {"end":    T_base_end   (end-effector pose in the robot base frame),
     "marker": T_cam_marker (board pose in the camera optical frame, e.g. from cv2.solvePnP)}, ... ]

Every pose (both files) is a 4x4 row-major matrix [[r00, r01, r02, x], [..], [..], [0, 0, 0, 1]] or
{"position": [x, y, z], "quaternion": [qx, qy, qz, qw]} (scalar last, as in ROS). "end" is what the robot
reports whatever the mount. An object {"poses": [...], "truth": POSE} is accepted too; the truth (T_end_cam,
or T_base_cam for eye-to-hand) is then compared against.

With neither, it writes a synthetic 20-pose set with a known camera mount and moderate marker noise
(0.05 deg and 0.3 mm per axis) to <demo-dir>/hand_eye_demo_poses.json, calibrates it, writes
<demo-dir>/hand_eye_demo_result.json and prints the error against the truth (and OpenCV's on the same poses).
--demo-images DIR instead renders a synthetic image set of the --setup (12 views of a ChArUco board, its
poses.json and intrinsics.json) into DIR and calibrates it from the images.
"""

from __future__ import annotations

import argparse
import pathlib

from jaxgrasp.commands import prog_name

SETUPS = ("eye-in-hand", "eye-to-hand")


def parse_args(argv=None) -> argparse.Namespace:
    # a one-line usage: a bad flag reads as that line and the error (the full list is --help's)
    parser = argparse.ArgumentParser(prog=prog_name("calibrate"), description=__doc__,
                                     usage="%(prog)s [--poses FILE | --images DIR --board SPEC] [options]",
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--setup", choices=SETUPS, default=None,
                        help="camera mount: eye-in-hand (on the end effector; finds T_end_cam) or eye-to-hand "
                             "(fixed, board on the gripper; finds T_base_cam) (default: the image pose file's, "
                             "else eye-in-hand)")
    parser.add_argument("--poses", type=pathlib.Path,
                        help="pose file (JSON, formats above); default with --images: DIR/poses.json; without "
                             "either: the synthetic demo")
    parser.add_argument("--out", type=pathlib.Path,
                        help="result file (JSON); default <poses stem>_hand_eye.json beside --poses")
    parser.add_argument("--pairs", choices=("all", "consecutive"), default="all",
                        help="motion pairs (i, j) used: all i < j (default, as OpenCV) or consecutive only")
    images = parser.add_argument_group("calibration from images")
    images.add_argument("--images", type=pathlib.Path, help="folder of the board images named in the pose file")
    images.add_argument("--board", help="charuco:SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M,DICT[,legacy]")
    images.add_argument("--intrinsics", type=pathlib.Path,
                        help="camera intrinsics JSON (default: typical RealSense D435 640x480, not calibrated)")
    images.add_argument("--skip-undetected", action="store_true",
                        help="leave out images without a usable board instead of stopping")
    demo = parser.add_argument_group("synthetic demos (without --poses or --images)")
    demo.add_argument("--demo-dir", type=pathlib.Path, default=pathlib.Path("checkpoints/hand_eye_demo"),
                      help="where the demo pose and result files go (default: %(default)s)")
    demo.add_argument("--demo-images", type=pathlib.Path,
                      help="render a synthetic ChArUco image set of --setup into this folder and calibrate it")
    demo.add_argument("--num-poses", type=int, default=None, help="demo poses (default: 20; 12 with --demo-images)")
    demo.add_argument("--seed", type=int, default=0, help="demo seed (default: %(default)s)")
    demo.add_argument("--rotation-noise-deg", type=float, default=0.05,
                      help="marker rotation noise, per axis, degrees (default: %(default)s)")
    demo.add_argument("--translation-noise-mm", type=float, default=0.3,
                      help="marker translation noise, per axis, mm (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.demo_images is not None:
        if args.images is not None or args.poses is not None:
            parser.error("--demo-images writes its own images and poses: leave out --images and --poses")
        args.images, args.board = args.demo_images, args.board or _demo_board()
        args.intrinsics = args.intrinsics or args.demo_images / "intrinsics.json"
    if args.images is not None:
        if args.demo_images is None and not args.images.is_dir():
            parser.error(f"--images {args.images}: no such folder")
        if not args.board:
            parser.error("--images needs --board charuco:SQUARES_X,SQUARES_Y,SQUARE_M,MARKER_M,DICT")
        from jaxgrasp.robot.charuco import BoardSpec

        try:
            args.board = BoardSpec.parse(args.board)
        except ValueError as exc:
            parser.error(str(exc))
        args.poses = args.poses or args.images / "poses.json"
        if args.demo_images is None and not args.poses.is_file():
            parser.error(f"--poses {args.poses}: no such file (the robot pose of each image; format in --help)")
        if args.demo_images is None and args.intrinsics is not None and not args.intrinsics.is_file():
            parser.error(f"--intrinsics {args.intrinsics}: no such file")
    elif args.board or args.intrinsics or args.skip_undetected:
        parser.error("--board, --intrinsics and --skip-undetected go with --images DIR")
    if args.poses is not None and not args.poses.is_file() and args.demo_images is None:
        parser.error(f"--poses {args.poses}: no such file")
    if args.num_poses is None:
        args.num_poses = 12 if args.demo_images is not None else 20
    if args.poses is None and args.num_poses < 3:
        parser.error(f"--num-poses {args.num_poses}: hand-eye calibration needs at least 3")
    return args


def _demo_board() -> str:
    from jaxgrasp.robot.calibration import DEMO_BOARD

    return DEMO_BOARD


def main(argv=None):
    args = parse_args(argv)
    from jaxgrasp.robot.calibration import calibrate_file, calibrate_images, run_demo, write_image_demo

    if args.demo_images is not None:
        write_image_demo(args.demo_images, setup=args.setup or "eye-in-hand", num_poses=args.num_poses,
                         seed=args.seed, board=args.board)
        print(f"wrote {args.num_poses} synthetic {args.setup or 'eye-in-hand'} views of {args.board} with their "
              f"robot poses and the truth to {args.demo_images}")
    if args.images is not None:
        from jaxgrasp.robot.camera import REALSENSE_D435_640X480
        from jaxgrasp.robot.charuco import read_intrinsics

        if args.intrinsics is None:
            K, dist = REALSENSE_D435_640X480, None
            print("no --intrinsics: using the typical RealSense D435 640x480 values (fx = fy = 615, centre 320, "
                  "240), not your camera's calibration; the board poses, and the result, are only as good as these")
        else:
            K, dist = read_intrinsics(args.intrinsics)
        out = args.out or args.poses.with_name(args.poses.stem + "_hand_eye.json")
        report = calibrate_images(args.images, args.poses, args.board, K, dist, out_path=out, setup=args.setup,
                                  pairs=args.pairs, skip_undetected=args.skip_undetected)
        print(f"calibrated {report.num_poses} images of {args.images} ({args.board}) with the poses of {args.poses}")
    elif args.poses is None:
        poses_path, report = run_demo(args.demo_dir, num_poses=args.num_poses, seed=args.seed,
                                      rotation_noise_deg=args.rotation_noise_deg,
                                      translation_noise_mm=args.translation_noise_mm, pairs=args.pairs)
        print(f"no --poses given: wrote a synthetic set of {args.num_poses} poses with a known T_end_cam and marker "
              f"noise {args.rotation_noise_deg} deg / {args.translation_noise_mm} mm per axis to {poses_path}")
    else:
        out = args.out or args.poses.with_name(args.poses.stem + "_hand_eye.json")
        report = calibrate_file(args.poses, out, pairs=args.pairs, setup=args.setup or "eye-in-hand")
        print(f"calibrated {args.poses}")
    print(report.text())
    return report


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
