"""Grasp trials in a pybullet simulation: success rate (95% Wilson interval), attempts per second, a JSON
record and pictures of a few trials (see jaxgrasp.sim.benchmark). Needs pybullet: pip install 'jaxgrasp[sim]'.

    python -m train.simulate --ckpt checkpoints/cornell.ckpt --mode isolated --objects test --trials 50
    python -m train.simulate --oracle --mode clutter          # the simulator's ceiling (ground truth)
    python -m train.simulate --random --objects household     # the floor
    python -m train.simulate                                  # checkpoints/cornell.ckpt if present, else --oracle

Deterministic given --seed (trial i's scene comes from the seed and i alone).
"""

from __future__ import annotations

import argparse
import os
import sys

from jaxgrasp.commands import prog_name

DEFAULT_CKPT = os.path.join("checkpoints", "cornell.ckpt")


def parse(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog=prog_name("simulate"), description=__doc__.split("\n\n")[0])
    policy = parser.add_mutually_exclusive_group()
    policy.add_argument("--ckpt", default=None, help=f"checkpoint of the detector policy (default: {DEFAULT_CKPT} "
                        "when it exists, else the oracle)")
    policy.add_argument("--oracle", action="store_true",
                        help="ground-truth grasps across each object's smallest extent")
    policy.add_argument("--random", action="store_true", help="random pixel (object or table) and angle")
    parser.add_argument("--no-clearance", action="store_true",
                        help="detector: take its best grasp as it is, without first preferring, among its 5 best, "
                             "those whose fingers have room in the depth frame (jaxgrasp.sim.policies.FingerClearance)")
    parser.add_argument("--mode", choices=("isolated", "clutter"), default="isolated", help="(default: %(default)s)")
    parser.add_argument("--objects", choices=("test", "household", "train"), default="test",
                        help="object set: the 100 test random_urdfs, the household models, or the train ones")
    parser.add_argument("--trials", type=int, default=20, help="trials (scenes) (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="(default: %(default)s)")
    parser.add_argument("--pictures", type=int, default=4, help="trials drawn as PNGs (default: %(default)s)")
    parser.add_argument("--out", default=None,
                        help="output folder (default: runs/simulate/<policy>-<mode>-<objects>-s<seed>)")
    parser.add_argument("--quick", action="store_true", help="3 trials, for a smoke test")
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error(f"--trials must be at least 1, got {args.trials}")
    if args.seed < 0:
        parser.error(f"--seed must be a non-negative integer, got {args.seed}")
    if args.ckpt is not None and not os.path.isdir(args.ckpt):
        parser.error(f"--ckpt {args.ckpt}: no such checkpoint directory")
    return args


def main(argv=None) -> dict:
    args = parse(argv)
    from jaxgrasp.sim.benchmark import BenchmarkConfig, run_benchmark
    from jaxgrasp.sim.policies import DetectorPolicy, FingerClearance, OraclePolicy, RandomPolicy
    from jaxgrasp.sim.world import GripperConfig

    if args.oracle:
        policy, note = OraclePolicy(), "oracle (simulator ground truth)"
    elif args.random:
        policy, note = RandomPolicy(), "random"
    else:
        ckpt = args.ckpt or (DEFAULT_CKPT if os.path.isdir(DEFAULT_CKPT) else None)
        if ckpt is None:
            policy, note = OraclePolicy(), f"oracle: no --ckpt given and no {DEFAULT_CKPT}, so the oracle policy runs"
        else:
            from jaxgrasp.detect import GraspDetector

            detector = GraspDetector.from_checkpoint(ckpt)
            gripper = GripperConfig()  # the world's gripper, the benchmark's opening margin
            check = None if args.no_clearance else FingerClearance(
                opening_margin=BenchmarkConfig.opening_margin, finger_thickness=gripper.finger_thickness,
                finger_width=gripper.finger_width)
            policy = DetectorPolicy(detector, clearance=check)
            note = f"detector {detector.source}" + ("" if check else " (no finger-clearance check)")
    config = BenchmarkConfig(mode=args.mode, objects=args.objects, trials=3 if args.quick else args.trials,
                             seed=args.seed, pictures=args.pictures)
    out = args.out or os.path.join("runs", "simulate", f"{policy.name}-{args.mode}-{args.objects}-s{args.seed}")
    print(f"policy: {note}; {config.trials} {args.mode} trial(s) on the {args.objects} objects, seed {args.seed}")
    sys.stdout.flush()

    def progress(i, trial):
        done = [a["success"] for a in trial["attempts"]]
        print(f"  trial {i + 1}/{config.trials}: {', '.join(trial['objects'])}: "
              f"{sum(done)}/{len(done)} grasp(s) succeeded ({trial['seconds']:.2f} s)")
        sys.stdout.flush()

    record = run_benchmark(policy, config, out, progress=progress)
    s, t = record["summary"], record["summary"]["timing"]
    pct = lambda v: f"{100 * v:.1f}%"  # noqa: E731
    if args.mode == "isolated":
        lo, hi = s["success_ci95"]
        print(f"grasp success {pct(s['success_rate'])} ({s['successes']}/{s['trials']} trials), 95% CI "
              f"[{pct(lo)}, {pct(hi)}] (Wilson)")
    else:
        lo, hi = s["grasp_success_ci95"]
        clo, chi = s["cleared_ci95"]
        print(f"grasp success per attempt {pct(s['grasp_success_rate'])} ({s['successes']}/{s['attempts']}), 95% CI "
              f"[{pct(lo)}, {pct(hi)}]; objects cleared {pct(s['cleared_rate'])} ({s['cleared']}/{s['objects']}), "
              f"95% CI [{pct(clo)}, {pct(chi)}] (Wilson)")
    print(f"of {s['attempts']} attempts: {s['no_grasp']} without a grasp, {s['blocked']} blocked on the way down, "
          f"{s['opening_at_max']} opened the gripper fully (grasp wider than its {record['gripper']['max_opening']} m)")
    print(f"{t['attempts_per_s']:.2f} attempts/s ({t['wall_s']:.1f} s for {s['attempts']} attempts; "
          f"per attempt: render "
          f"{1000 * t['mean_render_s']:.0f} ms, policy {1000 * t['mean_policy_s']:.0f} ms, physics "
          f"{1000 * t['mean_physics_s']:.0f} ms; scene setup {1000 * t['mean_setup_s']:.0f} ms per trial)")
    print(f"wrote {record['json']} and {len(record['pictures'])} picture(s) in {out}")
    return record


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
