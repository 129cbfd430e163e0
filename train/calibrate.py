"""Eye-in-hand hand-eye calibration: `python -m train.calibrate --poses poses.json --out hand_eye.json`.

Finds T_end_cam, the camera's pose in the end-effector (flange) frame, from N >= 3 robot poses (10-20
advised, tilted 10-35 deg about different axes) with the marker board's pose seen from each, and prints the
per-pair residuals of A X = X B (rotation deg, translation mm). Method: Park-Martin rotation over all pose
pairs, translation by QR least squares (jaxgrasp.robot.handeye).

Pose file (metres), a list with one entry per robot pose:

  [ {"end":    T_base_end   (end-effector pose in the robot base frame),
     "marker": T_cam_marker (board pose in the camera optical frame, e.g. from cv2.solvePnP)}, ... ]

  each pose a 4x4 row-major matrix [[r00, r01, r02, x], [..], [..], [0, 0, 0, 1]]
  or {"position": [x, y, z], "quaternion": [qx, qy, qz, qw]} (scalar last, as in ROS).
  An object {"poses": [...], "truth": POSE} is accepted too; the truth (T_end_cam) is then compared against.

With no --poses it writes a synthetic 20-pose set with a known camera mount and moderate marker noise
(0.05 deg and 0.3 mm per axis) to <demo-dir>/hand_eye_demo_poses.json, calibrates it, writes
<demo-dir>/hand_eye_demo_result.json and prints the error against the truth (and OpenCV's on the same poses).
"""

from __future__ import annotations

import argparse
import pathlib


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m train.calibrate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--poses", type=pathlib.Path, help="pose file (JSON, format above); default: synthetic demo")
    parser.add_argument("--out", type=pathlib.Path,
                        help="result file (JSON); default <poses stem>_hand_eye.json beside --poses")
    parser.add_argument("--pairs", choices=("all", "consecutive"), default="all",
                        help="motion pairs (i, j) used: all i < j (default, as OpenCV) or consecutive only")
    demo = parser.add_argument_group("synthetic demo (without --poses)")
    demo.add_argument("--demo-dir", type=pathlib.Path, default=pathlib.Path("checkpoints/hand_eye_demo"),
                      help="where the demo pose and result files go (default: %(default)s)")
    demo.add_argument("--num-poses", type=int, default=20, help="demo poses (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=0, help="demo seed (default: %(default)s)")
    demo.add_argument("--rotation-noise-deg", type=float, default=0.05,
                      help="marker rotation noise, per axis, degrees (default: %(default)s)")
    demo.add_argument("--translation-noise-mm", type=float, default=0.3,
                      help="marker translation noise, per axis, mm (default: %(default)s)")
    args = parser.parse_args(argv)
    if args.poses is not None and not args.poses.is_file():
        parser.error(f"--poses {args.poses}: no such file")
    if args.poses is None and args.num_poses < 3:
        parser.error(f"--num-poses {args.num_poses}: hand-eye calibration needs at least 3")
    return args


def main(argv=None):
    args = parse_args(argv)
    from jaxgrasp.robot.calibration import calibrate_file, run_demo

    if args.poses is None:
        poses_path, report = run_demo(args.demo_dir, num_poses=args.num_poses, seed=args.seed,
                                      rotation_noise_deg=args.rotation_noise_deg,
                                      translation_noise_mm=args.translation_noise_mm, pairs=args.pairs)
        print(f"no --poses given: wrote a synthetic set of {args.num_poses} poses with a known T_end_cam and marker "
              f"noise {args.rotation_noise_deg} deg / {args.translation_noise_mm} mm per axis to {poses_path}")
    else:
        out = args.out or args.poses.with_name(args.poses.stem + "_hand_eye.json")
        report = calibrate_file(args.poses, out, pairs=args.pairs)
        print(f"calibrated {args.poses}")
    print(report.text())
    return report


if __name__ == "__main__":
    main()
