"""Write a grasp data set whose labels were tried in simulation (see jaxgrasp.sim.dataset), in the Cornell
layout: positives (cpos) lifted the object, negatives (cneg) did not. Needs pybullet: pip install 'jaxgrasp[sim]'.

    python -m train.make_sim_dataset --out data/sim-single --count 1000 --seed 0
    python -m train.make_sim_dataset --clutter --count 200       # 3-5 objects per scene, with object ids

Scenes use the 900 train random_urdfs only (the 100 test ones stay for python -m train.simulate).
`jaxgrasp.data.CornellReader(DIR)` reads the result.
"""

from __future__ import annotations

import argparse
import os
import sys

from jaxgrasp.commands import prog_name


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog=prog_name("make_sim_dataset"), description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None, help="output folder (default: data/sim-single, or data/sim-clutter "
                        "with --clutter)")
    parser.add_argument("--count", type=int, default=10, help="number of scenes (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="scene i uses (seed, i) (default: %(default)s)")
    parser.add_argument("--clutter", action="store_true", help="3-5 objects per scene")
    parser.add_argument("--centres", type=int, default=6, help="candidate centres per object (default: %(default)s)")
    parser.add_argument("--angles", type=int, default=6, help="candidate angles per centre (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="2 scenes, 3 centres x 4 angles: a smoke test")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")
    if args.seed < 0:
        parser.error(f"--seed must be a non-negative integer, got {args.seed}")
    if args.centres < 1 or args.angles < 1:
        parser.error("--centres and --angles must be at least 1")

    from jaxgrasp.sim.dataset import SimDatasetConfig, make_sim_dataset

    config = SimDatasetConfig(count=2 if args.quick else args.count, seed=args.seed, clutter=args.clutter,
                              centres=3 if args.quick else args.centres, angles=4 if args.quick else args.angles)
    out = args.out or os.path.join("data", "sim-clutter" if args.clutter else "sim-single")
    kind = "clutter" if args.clutter else "single-object"
    print(f"rendering {config.count} {kind} scene(s) of the train random_urdfs (seed {args.seed}), "
          f"{config.centres} x {config.angles} candidate grasps per object, each tried in simulation")
    sys.stdout.flush()

    def progress(i, scene):
        print(f"  scene {i + 1}/{config.count}: {', '.join(scene['objects'])}: {len(scene['positives'])} of "
              f"{scene['tries']} candidates lifted the object")
        sys.stdout.flush()

    info = make_sim_dataset(out, config, progress=progress)
    print(f"wrote {info['scenes']} scenes to {os.path.abspath(out)} in {info['seconds']:.1f} s "
          f"({info['scenes_per_min']:.1f} scenes/min, {info['tries_per_s']:.1f} grasp tries/s)")
    print(f"  {info['positives']} positive and {info['negatives']} negative rectangles "
          f"({info['positives'] / info['scenes']:.1f} positives per scene; {info['redrawn']} scene(s) redrawn for "
          f"having none); read it with jaxgrasp.data.CornellReader({out!r})")
    return info


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
