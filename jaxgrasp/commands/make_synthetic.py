"""Write a synthetic table-top grasp data set in the Cornell layout (see jaxgrasp.data.synthetic).

    python -m train.make_synthetic --out data/synthetic-single --count 1000 --seed 0
    python -m train.make_synthetic --multi --count 200        # -> data/synthetic-multi

Sample i lands in folder {(100+i)//100:02d} as pcd{100+i:04d}*, exactly like the real Cornell set, so
`jaxgrasp.data.CornellReader(DIR)` reads it. A folder whose metadata.json already matches the arguments
is left alone unless --force is given.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from jaxgrasp.commands import prog_name


def _disk_use(path: str) -> int:
    total = 0
    for folder, _, files in os.walk(path):
        for name in files:
            total += os.path.getsize(os.path.join(folder, name))
    return total


def main(argv=None) -> dict | None:
    parser = argparse.ArgumentParser(prog=prog_name("make_synthetic"), description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None,
                        help="output folder (default: data/synthetic-single, or data/synthetic-multi with --multi)")
    parser.add_argument("--count", type=int, default=100, help="number of samples (default: 100)")
    parser.add_argument("--seed", type=int, default=0, help="data set seed; sample i uses (seed, i) (default: 0)")
    parser.add_argument("--multi", action="store_true", help="3-6 objects per scene with object ids (cpos_ids.txt)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="processes (default: min(2, CPUs)); the output does not depend on it")
    parser.add_argument("--force", action="store_true", help="regenerate even if metadata.json matches")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")
    if args.seed < 0:
        parser.error(f"--seed must be a non-negative integer, got {args.seed}")
    if args.workers < 1:
        parser.error(f"--workers must be at least 1, got {args.workers}")

    from jaxgrasp.data import synthetic

    out = args.out or os.path.join("data", "synthetic-multi" if args.multi else "synthetic-single")
    mode = "multi" if args.multi else "single"
    if not args.force and synthetic.dataset_is_current(out, args.count, args.seed, multi=args.multi):
        print(f"{out}: already holds {args.count} {mode}-object samples of seed {args.seed} "
              f"(generator v{synthetic.GENERATOR_VERSION}); nothing to do (--force regenerates)")
        return None
    start = time.perf_counter()
    info = synthetic.generate_dataset(out, args.count, args.seed, multi=args.multi, workers=args.workers,
                                      progress=not args.no_progress)
    seconds = time.perf_counter() - start
    size = _disk_use(out)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"wrote {args.count} {mode}-object samples (seed {args.seed}) to {os.path.abspath(out)} in {seconds:.1f} s "
          f"({args.count / seconds:.1f} samples/s, {args.workers} worker(s), load average {load:.1f})")
    print(f"  {info['positives']} positive and {info['negatives']} negative rectangles "
          f"({info['positives'] / args.count:.1f} positives per sample)")
    print(f"  disk use {size / 2**20:.1f} MiB ({size / args.count / 2**20:.2f} MiB per sample); "
          f"read it with jaxgrasp.data.CornellReader({out!r})")
    sys.stdout.flush()
    return {**info, "seconds": seconds, "bytes": size}


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
