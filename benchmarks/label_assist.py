"""How much drawing the labeller's proposals save, on real photographs whose rectangles are known.

    python -m benchmarks.label_assist                      # the shipped RGB model, its held-out real crops
    python -m benchmarks.label_assist --quick              # 24 crops: the path only

`python -m train.label` shows the model's top grasps (`--proposals`, default 5, above `--threshold`) as
proposals a user accepts with one key. A proposal can be accepted as it is when it is right by the rectangle
metric (angle within 30 degrees and IoU above 0.25 with some true rectangle). On each image this counts the
proposals shown and the right ones, and from them: the share of proposals a user could accept, the images
with at least one (and with the best one right), and the drags saved for a user who labels `--wanted` grasps
an image (3, as the re-annotated Cornell frames have): min(right, wanted) of them need no drawing.

Images: the crops of the 118 source photographs the shipped model never trained on (the validation part of
its by-source 0.8 split, seed 0: the registry's 469 crops), through the labeller's own detector at the crops'
training input (224 px crop, 128 px), and the two full Cornell frames of ../shared through the labeller's own
store and proposer (the path a user's 640x480 frames take). Writes benchmarks/results/label_assist[-quick].json.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import environment, finish, print_environment, table  # noqa: E402

SHARED = REPO.parent / "shared" / "data" / "real"
MODEL = "cbam-aspp-squeezenet-cornell-rgb"


def score(proposals, truths, wanted: int) -> dict:
    """One image: proposals shown, right ones, whether the best is right, drags saved out of `wanted`."""
    from jaxgrasp.grasp import grasp_correct

    right = [grasp_correct(g, truths) for g in proposals]
    return {"shown": len(right), "right": int(sum(right)), "best_right": bool(right and right[0]),
            "saved": min(int(sum(right)), wanted)}


def summarise(rows: list[dict], wanted: int) -> dict:
    shown, right = sum(r["shown"] for r in rows), sum(r["right"] for r in rows)
    return {"images": len(rows), "proposals": shown, "right": right,
            "acceptable_share": right / max(shown, 1),
            "images_with_an_acceptable_one": float(np.mean([r["right"] > 0 for r in rows])),
            "best_one_right": float(np.mean([r["best_right"] for r in rows])),
            "mean_acceptable_per_image": right / max(len(rows), 1),
            "drags_saved_share": sum(r["saved"] for r in rows) / (wanted * max(len(rows), 1))}


def held_out_crops(limit: int | None):
    """(reader, indices) of the shipped RGB model's validation crops (never trained on)."""
    from jaxgrasp.pretrained import MODELS, checkpoint_config
    from jaxgrasp.training.checkpoint_eval import config_from_checkpoint
    from jaxgrasp.training.data import dataset_and_split

    config = config_from_checkpoint(checkpoint_config(MODELS[MODEL]), dataset_path=str(SHARED / "cornell-crops-train"))
    reader, split = dataset_and_split(config, say=lambda *a: None)
    indices = split.indices(reader, "val")
    return reader, indices[:limit] if limit else indices


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", default=f"pretrained:{MODEL}", help="as train.label --model (default: %(default)s)")
    p.add_argument("--proposals", type=int, default=5, help="proposals shown per image (default: %(default)s)")
    p.add_argument("--threshold", type=float, default=None,
                   help="quality floor of a proposal (default: train.label's)")
    p.add_argument("--wanted", type=int, default=3, help="grasps a user labels per image (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="24 crops only")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    start = time.perf_counter()
    from jaxgrasp.commands.label import build_proposer, parser
    from jaxgrasp.label.store import FrameStore

    threshold = parser().get_default("threshold") if args.threshold is None else args.threshold
    env = environment("default")
    print_environment(env)
    if not SHARED.is_dir():
        sys.exit(f"label_assist: the real samples are not at {SHARED}")
    frames = FrameStore(SHARED / "cornell")  # read only: the store writes on a save, and none is made here
    proposer = build_proposer(args.model, frames, args.proposals, threshold)
    detector = proposer.detector
    print(f"proposals: top {args.proposals} of {detector.source} above quality {threshold}")

    results = {}
    reader, indices = held_out_crops(24 if args.quick else None)
    crop_detector = dataclasses.replace(detector, spec=dataclasses.replace(detector.spec, crop_size=224))
    rows = []
    for n, i in enumerate(indices):
        sample = reader.load(i)
        if len(sample.rectangles) == 0:
            continue
        rows.append(score(crop_detector.detect(rgb=sample.rgb, max_grasps=args.proposals), sample.rectangles,
                          args.wanted))
        if (n + 1) % 100 == 0:
            print(f"  {n + 1}/{len(indices)} crops", flush=True)
    results["held-out crops"] = summarise(rows, args.wanted)

    from jaxgrasp.data.cornell import read_rectangles

    rows = []
    for frame in frames.frames.values():
        truths, _ = read_rectangles(frame.path("cpos.txt"))
        grasps, _ = proposer(frame)
        rows.append(score(grasps, truths, args.wanted))
    results["Cornell frames (640x480)"] = summarise(rows, args.wanted)

    table_rows = [dict(set=k, **v) for k, v in results.items()]
    print(table(table_rows, [("images of", "set", ""), ("images", "images", ""), ("shown", "proposals", ""),
                             ("acceptable", "acceptable_share", ".1%"),
                             ("images with one", "images_with_an_acceptable_one", ".1%"),
                             ("best one right", "best_one_right", ".1%"),
                             ("acceptable / image", "mean_acceptable_per_image", ".2f"),
                             (f"drags saved of {args.wanted}", "drags_saved_share", ".1%")]))
    return finish({"environment": env, "model": detector.source, "proposals": args.proposals, "threshold": threshold,
                   "wanted": args.wanted, "quick": args.quick, "results": results}, "label_assist", args.out, start)


if __name__ == "__main__":
    main()
