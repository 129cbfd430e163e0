"""Which map the class head's grasps are decoded from, scored on real crops.

    python benchmarks/decoding.py                  # the real-crop runs in checkpoints/ (Table 2, long runs), val
    python benchmarks/decoding.py --ckpt checkpoints/real-long/cbam-squeezenet-e24.ckpt --split test
    python benchmarks/decoding.py --quick          # a random network on 4 synthetic images: the path only

The class head has two maps a grasp's quality can come from: its regressed 'quality' map (MSE against the
GG-CNN target) and its classifier's grasp probability, 1 - p(background) (`jaxgrasp.decode`'s choice since
2026-12-18, docs/real-crops.md). A third decoding averages that probability, the class scores and the width
with those of the mirrored input (test-time flip: twice the forward passes). Each checkpoint's chosen step is
scored on one split with all three, per crop; the table gives top-1 per run and the paired mean difference.
Choose a decoding on val, not test. Writes benchmarks/results/decoding[-quick].json.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import environment, finish, print_environment, table  # noqa: E402

from jaxgrasp import runtime  # noqa: E402

DECODINGS = ("quality map", "grasp probability", "grasp probability + flip")
SPLIT_FILE = "docs/results/real/split.json"
DEFAULT_RUNS = ("checkpoints/paper-real/*/seed*.ckpt", "checkpoints/real-long/*.ckpt")


def decode_one(decoding: str, maps: dict, mirrored: dict, min_distance: int) -> list:
    """Top-1 grasp of one image's class-head maps (1, H, W[, k]) under `decoding`; `mirrored`: the maps of the
    mirrored input (as the network gave them)."""
    from scipy import ndimage

    from jaxgrasp.decode import Q_SIGMA, decode_grasps, decode_maps, flip_average, grasp_maps

    if decoding == "grasp probability + flip":
        maps = flip_average(maps, mirrored)
    one = {k: np.asarray(v)[0] for k, v in maps.items()}
    if decoding != "quality map":
        return decode_maps(one, max_grasps=1, min_distance=min_distance)
    _, angle, width = grasp_maps(one)  # the class angle and the width as decoding reads them
    quality = ndimage.gaussian_filter(np.asarray(one["quality"], np.float64)[..., 0], Q_SIGMA, mode="nearest",
                                      truncate=4.0)
    return decode_grasps(quality, angle, width, max_grasps=1, min_distance=min_distance)


def score_batch(outputs: dict, mirrored: dict, rectangles, counts, min_distance: int) -> dict[str, list[bool]]:
    """Per image with ground truth: is the top-1 grasp correct, for each decoding."""
    from jaxgrasp.grasp import grasp_correct

    correct: dict[str, list[bool]] = {d: [] for d in DECODINGS}
    for i in range(len(counts)):
        n = int(counts[i])
        if n == 0:
            continue
        truths = np.asarray(rectangles[i][:n], np.float64)
        one = {k: np.asarray(v)[i:i + 1] for k, v in outputs.items()}
        mirror = {k: np.asarray(v)[i:i + 1] for k, v in mirrored.items()}
        for d in DECODINGS:
            grasps = decode_one(d, one, mirror, min_distance)
            correct[d].append(bool(grasps) and grasp_correct(grasps[0], truths))
    return correct


def score_checkpoint(ckpt: pathlib.Path, split: str, split_file: str) -> dict[str, list[bool]]:
    import jax
    import jax.numpy as jnp

    from jaxgrasp import models
    from jaxgrasp.checkpoint import read_checkpoint
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import make_loader
    from jaxgrasp.decode import decode_distance
    from jaxgrasp.training.checkpoint_eval import config_from_checkpoint
    from jaxgrasp.training.data import dataset_and_split

    checkpoint = read_checkpoint(ckpt, "best")
    if checkpoint.network["options"].get("head", "classification") != "classification":
        raise SystemExit(f"{ckpt}: a {checkpoint.network['options']['head']} head; the decodings compared here are "
                         f"the class head's")
    config = config_from_checkpoint(checkpoint.config, split_file=split_file)
    reader, data_split = dataset_and_split(config, say=lambda text: None)
    model = models.build(checkpoint.network["name"], **checkpoint.network["options"])
    forward = jax.jit(lambda v, x: model.apply(v, x, train=False))
    loader = make_loader(reader, data_split.indices(reader, split), PipelineConfig.from_train(config), train=False)
    correct: dict[str, list[bool]] = {d: [] for d in DECODINGS}
    distance = decode_distance(config.input_size, config.crop_size)
    try:
        for batch in loader:
            valid = np.asarray(batch.get("valid", np.ones(len(batch["image"]), bool)), bool)
            x = jnp.asarray(batch["image"])
            outputs, flipped = forward(checkpoint.variables, x), forward(checkpoint.variables, x[:, :, ::-1])
            counts = np.where(valid, np.asarray(batch["num_rectangles"]), 0)
            for d, v in score_batch(outputs, flipped, batch["rectangles"], counts, distance).items():
                correct[d].extend(v)
    finally:
        getattr(loader, "close", lambda: None)()
    return correct


def quick_scores() -> dict[str, list[bool]]:
    """A random class-head network on a synthetic batch: checks the path, not the figures."""
    import jax
    from _train import recipe_model, synthetic_batch

    from jaxgrasp import models
    from jaxgrasp.grasp import Grasp

    model, _, _ = recipe_model("squeezenet")
    data = synthetic_batch(4, 48)
    variables = models.random_variables(model, 0)
    forward = jax.jit(lambda v, x: model.apply(v, x, train=False))
    outputs, flipped = forward(variables, data["image"]), forward(variables, data["image"][:, :, ::-1])
    rects = np.stack([Grasp(24, 24, 0.3, 10, 5).to_rectangle()[None]] * 4)
    return score_batch(outputs, flipped, rects, np.ones(4, int), min_distance=3)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ckpt", nargs="+", default=None, help="checkpoint directories (default: the real-crop "
                                                                 f"runs, {' and '.join(DEFAULT_RUNS)})")
    parser.add_argument("--split", default="val", help="val (default) or test: choose on val")
    parser.add_argument("--split-file", default=SPLIT_FILE, help=f"the runs' split (default: {SPLIT_FILE})")
    parser.add_argument("--quick", action="store_true", help="a random network on synthetic images: the path only")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    runtime.configure_cpu()
    env = environment(runtime.allocator_description())
    print_environment(env)
    start = time.perf_counter()
    if args.quick:
        runs = {"random network (quick)": quick_scores()}
    else:
        paths = [pathlib.Path(p) for p in args.ckpt] if args.ckpt else sorted(
            p for pattern in DEFAULT_RUNS for p in REPO.glob(pattern) if p.is_dir())
        if not paths:
            raise SystemExit(f"no checkpoints: none of {', '.join(DEFAULT_RUNS)} exists (--ckpt DIR ...)")
        runs = {}
        for i, path in enumerate(paths, 1):
            runs[str(path.relative_to(REPO) if path.is_relative_to(REPO) else path)] = score_checkpoint(
                path, args.split, args.split_file)
            print(f"[{i}/{len(paths)}] {path.name}: " + ", ".join(
                f"{d} {100 * np.mean(v):.1f}%" for d, v in list(runs.values())[-1].items()), flush=True)
    rows = [{"run": name, "images": len(c[DECODINGS[0]]), **{d: 100 * float(np.mean(c[d])) for d in DECODINGS}}
            for name, c in runs.items()]
    diffs = {d: [r[d] - r[DECODINGS[0]] for r in rows] for d in DECODINGS[1:]}
    print(f"\n== top-1 % on {args.split} ({'quick: meaningless' if args.quick else args.split_file}) ==")
    print(table(rows, [("run", "run", ""), ("images", "images", "d")] + [(d, d, ".1f") for d in DECODINGS]))
    for d, v in diffs.items():
        spread = statistics.stdev(v) if len(v) > 1 else 0.0
        print(f"{d} - quality map: mean {statistics.mean(v):+.2f} points over {len(v)} run(s) (sd {spread:.2f}), "
              f"{sum(x > 0 for x in v)} up, {sum(x < 0 for x in v)} down")
    result = {"benchmark": "decoding", "quick": args.quick, "environment": env, "split": args.split,
              "split_file": args.split_file, "rows": rows, "paired_differences": diffs}
    return finish(result, "decoding", args.out, start)


if __name__ == "__main__":
    main()
