"""Look at a data set before training on it: counts, and a PNG grid of samples with their rectangles.

    python -m train.inspect_data --dataset cornell --dataset-path PATH [--out FILE.png]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from jaxgrasp.commands import prog_name
from jaxgrasp.data import READERS, open_dataset
from jaxgrasp.data.images import depth_to_rgb, draw_rectangles, tile_images, write_rgb


def summarise(reader) -> dict:
    """Counts over all samples, from the label files only."""
    per_sample, skipped, with_ids, ids, with_negatives = [], 0, 0, set(), 0
    for i in range(len(reader)):
        sample = reader.load(i, rgb=False, depth=False)
        per_sample.append(len(sample.rectangles))
        skipped += sample.skipped_rectangles
        if sample.object_ids is not None:
            with_ids += 1
            ids.update(int(v) for v in sample.object_ids)
        with_negatives += sample.negatives is not None
    counts = np.asarray(per_sample)
    return {"samples": len(counts), "rectangles": int(counts.sum()), "rectangles_min": int(counts.min()),
            "rectangles_mean": float(counts.mean()), "rectangles_max": int(counts.max()),
            "samples_without_rectangles": int((counts == 0).sum()), "skipped_rectangles": skipped,
            "samples_with_object_ids": with_ids, "distinct_object_ids": len(ids),
            "samples_with_negatives": with_negatives}


def main(argv=None) -> str:
    parser = argparse.ArgumentParser(
        prog=prog_name("inspect_data"),
        description="Print sample/rectangle counts of a grasp data set and write a PNG grid of its first samples "
                    "with their rectangles (red: opening-width edges p0->p1, p2->p3; blue: jaw edges).")
    parser.add_argument("--dataset", required=True, choices=sorted(READERS), help="data set format")
    parser.add_argument("--dataset-path", required=True, help="root folder of the data set")
    parser.add_argument("--out", help="PNG to write (default: inspect_<dataset>.png in the current folder)")
    parser.add_argument("--count", type=int, default=8, help="samples in the grid (default %(default)s)")
    parser.add_argument("--no-depth", action="store_true", help="do not load depth")
    parser.add_argument("--depth", choices=["perfect", "stereo"], default="perfect",
                        help="Jacquard: which depth image (default %(default)s)")
    parser.add_argument("--allow-missing-grasps", action="store_true",
                        help="Jacquard: views without a _grasps.txt file count as 0 rectangles instead of an error")
    args = parser.parse_args(argv)

    options = {}
    if args.no_depth:
        options["use_depth"] = False
    if args.dataset == "jacquard":
        options.update(depth=args.depth, require_grasps=not args.allow_missing_grasps)
    reader = open_dataset(args.dataset, args.dataset_path, **options)

    stats = summarise(reader)
    print(f"{args.dataset} at {args.dataset_path}: {stats['samples']} samples, {stats['rectangles']} rectangles")
    print(f"rectangles per sample: min {stats['rectangles_min']}, mean {stats['rectangles_mean']:.2f}, "
          f"max {stats['rectangles_max']} ({stats['samples_without_rectangles']} samples without any)")
    print(f"skipped rectangles (NaN coordinates): {stats['skipped_rectangles']}")
    print(f"object ids: {stats['samples_with_object_ids']} samples labelled, "
          f"{stats['distinct_object_ids']} distinct ids; negatives in {stats['samples_with_negatives']} samples")

    tiles, labels = [], []
    for i in range(min(args.count, len(reader))):
        sample = reader[i]
        if sample.depth is not None:
            d = sample.depth
            print(f"{sample.name}: depth {d.shape} min {d.min():.3f} median {np.median(d):.3f} max {d.max():.3f} m")
        base = sample.rgb if sample.rgb is not None else depth_to_rgb(sample.depth)
        tiles.append(draw_rectangles(base, sample.rectangles, thickness=max(1, round(base.shape[1] / 320))))
        labels.append(f"{sample.name} ({len(sample.rectangles)})")
    out = args.out or f"inspect_{args.dataset}.png"
    write_rgb(out, tile_images(tiles, labels))
    print(f"wrote {os.path.abspath(out)}")
    return out


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
