"""Retrain a shipped model from its recipe and check its registry figure against the seed spread.

    python -m benchmarks.reproduce_pretrained                      # cbam-aspp-squeezenet-cornell-rgb, seeds 0 1
    python -m benchmarks.reproduce_pretrained --seeds 0 1 2 --out checkpoints/reproduce
    python -m benchmarks.reproduce_pretrained --quick              # 2 steps at 64 px: the path, not the figure

Each seed is one `train.pretrain --recipe cornell-crops --seed S` run (the seed also draws the by-source
split, so the spread includes the split's); the last step's validation top-1 is compared with the registry's.
The registry figure reproduces when it lies within the seeds' range widened by two standard deviations
(with two seeds, the range and the spread are the whole evidence: say so, do not read more into it).
About 40 minutes a seed on 2 cores; a seed whose run finished is scored again, not retrained.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys

MODEL = "cbam-aspp-squeezenet-cornell-rgb"
QUICK = dict(epochs=1, batches_per_epoch=2, val_batches=2, input_size=64)


def run_seed(seed: int, out: pathlib.Path, quick: bool, dataset_path: str | None = None) -> dict:
    """The last epoch's metrics of one recipe run (trained now, or read from a finished earlier one)."""
    name = f"seed{seed}.ckpt"
    from jaxgrasp.training.config import TrainConfig
    from jaxgrasp.training.recipes import RECIPES

    values = dict(RECIPES["cornell-crops"], recipe="cornell-crops", seed=seed, outdir=str(out), ckpt_name=name,
                  progress=False, **(QUICK if quick else {}))
    if dataset_path:
        values["dataset_path"] = dataset_path
    config = TrainConfig(**values).validate()
    metrics_file = config.log_dir / "metrics.jsonl"  # where the run writes it (seedS.logs)
    if metrics_file.is_file():
        rows = [json.loads(line) for line in metrics_file.read_text().splitlines() if line.strip()]
        if len(rows) == config.epochs:  # scored again, so that a decoder change since the run shows
            from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

            print(f"seed {seed}: finished earlier ({metrics_file}); scoring its last step again")
            return evaluate_checkpoint(out / name, step="latest", split="val", say=lambda text: None, progress=False)
    from jaxgrasp.training.loop import fit

    result = fit(config, say=lambda text: print(f"seed {seed}: {text}"))
    return dict(result.metrics, minutes=result.seconds / 60, images_per_s=result.train_images_per_s)


def verdict(figure: float, values: list[float]) -> tuple[bool, str]:
    """(reproduced?, the sentence that says so)."""
    spread = statistics.stdev(values) if len(values) > 1 else 0.0
    low, high = min(values) - 2 * spread, max(values) + 2 * spread
    ok = low <= figure <= high
    return ok, (f"registry {figure:.3f} is {'within' if ok else 'outside'} the seeds' range widened by 2 sd "
                f"[{low:.3f}, {high:.3f}] (seeds {', '.join(f'{v:.3f}' for v in values)}; sd {spread:.3f})")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.reproduce_pretrained", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="training seeds (default: 0 1)")
    p.add_argument("--out", default=None, help="runs folder (default: checkpoints/reproduce[-quick])")
    p.add_argument("--quick", action="store_true", help="2 steps at 64 px: checks the path, not the figure")
    p.add_argument("--dataset-path", default=None, help="the crops (default: the recipe's, ../shared/...)")
    args = p.parse_args(argv)
    from jaxgrasp import pretrained

    figure = pretrained.get(MODEL).accuracy["val_top1"]
    out = pathlib.Path(args.out or ("checkpoints/reproduce-quick" if args.quick else "checkpoints/reproduce"))
    out = out.absolute()
    rows = {seed: run_seed(seed, out, args.quick, args.dataset_path) for seed in args.seeds}
    print(f"\n{MODEL}: recipe cornell-crops, {'QUICK (meaningless figures), ' if args.quick else ''}"
          f"by-source validation top-1 of the last step")
    print("| seed | top-1 | top-5 | angle right | place right |\n|---|---|---|---|---|")
    for seed, r in rows.items():
        print(f"| {seed} | {r['val_accuracy']:.3f} | {r['val_top5_accuracy']:.3f} | {r['val_top1_angle_ok']:.3f} "
              f"| {r['val_top1_place_ok']:.3f} |")
    ok, sentence = verdict(figure, [r["val_accuracy"] for r in rows.values()])
    print(sentence)
    (out / "reproduce.json").write_text(json.dumps({"model": MODEL, "registry_val_top1": figure, "quick": args.quick,
                                                   "seeds": rows, "reproduced": ok, "verdict": sentence}, indent=1))
    return 0 if ok or args.quick else 1


if __name__ == "__main__":
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()
    sys.exit(main())
