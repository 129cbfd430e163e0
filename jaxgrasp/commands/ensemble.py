"""Join trained checkpoints of one network into one ensemble checkpoint: the members' maps averaged.

    python -m train.ensemble CKPT CKPT [CKPT ...] [--step best] [--out checkpoints/ensemble.ckpt]

The members are runs of one network and recipe with other seeds (`train.pretrain --seed K`). The result is a
checkpoint like any other: `train.evaluate`, `train.predict`, `train.export` (one export file holding every
member) and `GraspDetector` take it. It costs one forward pass per member (docs/real-crops.md).
"""

from __future__ import annotations

import argparse
import sys

from jaxgrasp.commands import prog_name

DEFAULT_OUT = "checkpoints/ensemble.ckpt"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=prog_name("ensemble"), description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="*", metavar="CKPT",
                   help="two or more checkpoint directories (or pretrained:NAME) of one network and input")
    p.add_argument("--step", default="best", help="the step read from each: best (by validation accuracy, the "
                                                  "default), latest or a number")
    p.add_argument("--out", default=DEFAULT_OUT, help="the ensemble checkpoint to write (default %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    args = p.parse_args(argv)
    if len(args.checkpoints) < 2:
        p.error(f"give two or more checkpoints to join (got {len(args.checkpoints)}), e.g. the runs of "
                f"`python -m train.pretrain --seed 0 --ckpt-name seed0.ckpt` and `--seed 1 --ckpt-name seed1.ckpt`")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from jaxgrasp.ensemble import join_checkpoints
    from jaxgrasp.pretrained import findable

    missing = [c for c in args.checkpoints if not findable(c)]
    if missing:
        print(f"ensemble: error: no checkpoint directory {', '.join(missing)}", file=sys.stderr)
        return 2
    try:
        report = join_checkpoints(args.checkpoints, args.out, step=args.step, overwrite=args.overwrite)
    except (ValueError, OSError) as exc:
        print(f"ensemble: error: {exc}", file=sys.stderr)
        return 2
    for path, step in report.members:
        print(f"  member: {path} step {step}")
    print(f"wrote {report.out}: {report.network['name']} x{report.network['options']['members']}, the members' "
          f"maps averaged (one forward pass each)")
    print(f"  score it: python -m train.evaluate --ckpt {report.out} [--split test]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
