"""The paper's offline data expansion: write N rotated/shifted 320x320 copies of each image in Cornell format.

    python -m train.expand --dataset-path IN --out OUT --factor N [--dataset cornell] [--seed S]

Without --dataset-path it expands a small demo set: 10 synthetic scenes generated into a temporary folder
(so the command runs with no arguments at all). The recipe is `jaxgrasp.data.expand`'s.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import tempfile

from jaxgrasp.commands import prog_name
from jaxgrasp.data.expand import MANIFEST_FILE, ExpandConfig, expand_dataset

DEMO_COUNT = 10


def _parser() -> argparse.ArgumentParser:
    d = ExpandConfig()
    p = argparse.ArgumentParser(prog=prog_name("expand"), description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", default="cornell", help="reader of the input (default %(default)s; see "
                   "jaxgrasp.data.READERS)")
    p.add_argument("--dataset-path", help="root folder of the input data set (default: a demo set of "
                   f"{DEMO_COUNT} synthetic scenes in a temporary folder)")
    p.add_argument("--out", default=os.path.join("out", "expanded"), help="output folder (default %(default)s)")
    p.add_argument("--factor", type=int, default=d.factor, help="copies per input image (default %(default)s)")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the rotations and shifts (default %(default)s)")
    p.add_argument("--max-rotation-deg", type=float, default=d.max_rotation_deg,
                   help="rotation uniform in [-this, this) degrees (default %(default)s)")
    p.add_argument("--max-shift", type=float, default=d.max_shift,
                   help="shift uniform in [-this, this] px per axis in the 501 px frame (default %(default)s)")
    p.add_argument("--pad", type=int, default=d.pad, help="px padded a side before resizing back (default %(default)s)")
    p.add_argument("--crop", type=int, default=d.crop, help="centre crop side, px (default %(default)s)")
    p.add_argument("--replicate-pad", type=int, default=d.replicate_pad,
                   help="edge-replicated px a side around the crop (default %(default)s)")
    p.add_argument("--output-size", type=int, default=d.output_size, help="output side, px (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> dict:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    config = ExpandConfig(factor=args.factor, pad=args.pad, crop=args.crop, replicate_pad=args.replicate_pad,
                          max_rotation_deg=args.max_rotation_deg, max_shift=args.max_shift,
                          output_size=args.output_size, seed=args.seed)
    with tempfile.TemporaryDirectory(prefix="jaxgrasp-expand-demo-") as tmp:
        source, dataset = args.dataset_path, args.dataset
        if source is None:
            from jaxgrasp.data.synthetic import generate_dataset

            source, dataset = os.path.join(tmp, "synthetic"), "cornell"
            generate_dataset(source, DEMO_COUNT, args.seed)
            print(f"no --dataset-path: generated {DEMO_COUNT} synthetic scenes (seed {args.seed}) to expand")
        elif not os.path.isdir(source):
            raise SystemExit(f"--dataset-path {source}: no such folder (expected a {dataset} data set root)")
        counts = expand_dataset(dataset, source, args.out, config, progress=not args.no_progress)
    print(f"expanded {counts['inputs'] - counts['failed_inputs']} of {counts['inputs']} images x{config.factor}: "
          f"wrote {counts['written']} samples ({counts['rectangles_kept']} rectangles) to "
          f"{os.path.abspath(counts['out'])}")
    print(f"dropped {counts['rectangles_dropped']} rectangles leaving the {config.output_size} px frame or the "
          f"{config.crop} px crop; {counts['empty_not_written']} copies without rectangles not written; "
          f"{counts['failed_inputs']} inputs failed to load")
    print(f"manifest (source sample and draw of each output): "
          f"{os.path.join(os.path.abspath(counts['out']), MANIFEST_FILE)}")
    print("settings: " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(config).items()))
    return counts


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
