"""Does transfer learning pay on a small multi-object set? `python -m benchmarks.transfer`

The paper's claim: fine-tuning the single-object network converges within about 20 epochs on a small
multi-object set. This script measures it on one fixed 7:3 split of the default fine-tuning set (60 synthetic
scenes, the test part untouched by training): for each training-set size (default 10, 20 and 42 scenes, nested
subsets of the 42 training scenes) and each seed, it runs `train.finetune`'s configuration twice on the same
budget: from `--init` (backbone frozen up to fire7, head re-initialised: the command's defaults) and from scratch
(`--init none`, everything trained). Per epoch it records object-level top-1 success on the test scenes (and
the single-grasp top-1), then writes

  <out>/transfer.json     every run's per-epoch curve and the summary table
  <out>/transfer.md       the table: final and best accuracy, epochs to reach 95% of the final accuracy
  <out>/transfer.png      accuracy per epoch, one panel per training-set size

"Final" is the last epoch's accuracy; "epochs to 95%" is the first epoch whose accuracy reaches 95% of it
(so a curve that ends at zero reaches it at epoch 1, which the table's final column makes plain).
Defaults (10 epochs of 30 batches of 4) take about 15 minutes on 2 cores with one seed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

METRIC = "val_object_accuracy"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.transfer", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--init", default="checkpoints/cornell.ckpt",
                   help="pretrained checkpoint (from python -m train.pretrain or train.import_torch)")
    p.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 42], help="training-set sizes in scenes")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (same for both arms)")
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--batches-per-epoch", type=int, default=30)
    p.add_argument("--input-size", type=int, default=None, help="default: train.finetune's")
    p.add_argument("--out", default="benchmarks/results/transfer", help="folder for the runs and the report")
    p.add_argument("--finetune-args", default="", help="extra train.finetune flags for both arms, one string")
    return p.parse_args(argv)


def epochs_to_fraction(curve: list[float], fraction: float = 0.95) -> int:
    """First epoch (1-based) whose value reaches `fraction` of the last epoch's."""
    target = fraction * curve[-1]
    return next(i + 1 for i, v in enumerate(curve) if v >= target - 1e-12)


def subset_split(full_split, sizes: list[int], seed: int, out: pathlib.Path) -> dict[int, pathlib.Path]:
    """Split files whose 'train' parts are nested random subsets of the full split's train part, the 'val'
    (= test) part unchanged, so every size is scored on the same scenes."""

    train = list(full_split.names["train"])
    if max(sizes) > len(train):
        raise SystemExit(f"--sizes: at most {len(train)} training scenes in this split, asked for {max(sizes)}")
    order = np.random.default_rng(seed).permutation(len(train))
    files = {}
    for n in sizes:
        names = {"train": [train[i] for i in sorted(order[:n])], "val": list(full_split.names["val"])}
        split = dataclasses.replace(full_split, names=names, fractions={"train": n, "val": len(names["val"])})
        files[n] = out / f"split-n{n}-s{seed}.json"
        split.save(files[n])
    return files


def run_arm(base, *, init: str | None, split_file: pathlib.Path, seed: int, outdir: pathlib.Path, name: str):
    from jaxgrasp.training.loop import fit

    config = dataclasses.replace(base, init=init, split_file=str(split_file), seed=seed, outdir=str(outdir),
                                 ckpt_name=f"{name}.ckpt", logdir=None, resume=False, progress=False,
                                 keep_best=1, **({} if init else {"freeze": (), "reinit": ()}))
    result = fit(config, say=lambda *_: None)
    rows = [json.loads(line) for line in (result.log_dir / "metrics.jsonl").read_text().splitlines()]
    return {"curve": [r[METRIC] for r in rows], "single_grasp": [r["val_accuracy"] for r in rows],
            "seconds": result.seconds, "train_images_per_s": result.train_images_per_s}


def summarise(runs: list[dict]) -> list[dict]:
    table = []
    for n in sorted({r["size"] for r in runs}):
        for arm in ("transfer", "scratch"):
            mine = [r for r in runs if r["size"] == n and r["arm"] == arm]
            final = [r["curve"][-1] for r in mine]
            table.append({"size": n, "arm": arm, "seeds": len(mine),
                          "final": float(np.mean(final)), "final_std": float(np.std(final)),
                          "best": float(np.mean([max(r["curve"]) for r in mine])),
                          "epochs_to_95": float(np.mean([epochs_to_fraction(r["curve"]) for r in mine])),
                          "single_grasp_final": float(np.mean([r["single_grasp"][-1] for r in mine])),
                          "minutes": float(np.mean([r["seconds"] for r in mine]) / 60)})
    return table


def markdown(table: list[dict], header: str) -> str:
    lines = [header, "", "| train scenes | init | seeds | object top-1 final | best | epochs to 95% of final "
             "| single-grasp top-1 final | minutes/run |", "|---|---|---|---|---|---|---|---|"]
    for t in table:
        lines.append(f"| {t['size']} | {t['arm']} | {t['seeds']} | {t['final']:.3f} ± {t['final_std']:.3f} | "
                     f"{t['best']:.3f} | {t['epochs_to_95']:.1f} | {t['single_grasp_final']:.3f} | "
                     f"{t['minutes']:.1f} |")
    return "\n".join(lines) + "\n"


def plot(runs: list[dict], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sizes = sorted({r["size"] for r in runs})
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.4), squeeze=False, sharey=True)
    for ax, n in zip(axes[0], sizes):
        for r in (r for r in runs if r["size"] == n):
            style = "-" if r["arm"] == "transfer" else "--"
            color = "tab:blue" if r["arm"] == "transfer" else "tab:orange"
            ax.plot(range(1, len(r["curve"]) + 1), r["curve"], style, color=color,
                    label=f"{r['arm']} (seed {r['seed']})")
        ax.set_title(f"{n} training scenes")
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("object top-1 on test scenes")
    axes[0][-1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    args = parse_args(argv)
    init = pathlib.Path(args.init)
    if not init.is_dir():
        sys.exit(f"--init {init}: no such checkpoint directory; run python -m train.pretrain first")
    from jaxgrasp.commands.finetune import parse_config

    flags = ["--init", str(init), "--epochs", str(args.epochs), "--batches-per-epoch", str(args.batches_per_epoch)]
    if args.input_size:
        flags += ["--input-size", str(args.input_size)]
    base = parse_config(flags + args.finetune_args.split())
    out = pathlib.Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)

    from jaxgrasp.training.data import dataset_and_split

    _, full_split = dataset_and_split(base)
    runs, start = [], time.perf_counter()
    total = len(args.sizes) * len(args.seeds) * 2
    for seed in args.seeds:
        splits = subset_split(full_split, args.sizes, seed, out)
        for n in args.sizes:
            for arm, arm_init in (("transfer", str(init)), ("scratch", None)):
                done = len(runs)
                print(f"[{done + 1}/{total}] {arm}, {n} training scenes, seed {seed} ...", flush=True)
                rec = run_arm(base, init=arm_init, split_file=splits[n], seed=seed, outdir=out / "runs",
                              name=f"{arm}-n{n}-s{seed}")
                runs.append({"arm": arm, "size": n, "seed": seed, **rec})
                print(f"    object top-1 per epoch: {' '.join(f'{v:.2f}' for v in rec['curve'])} "
                      f"({rec['seconds'] / 60:.1f} min)", flush=True)
    table = summarise(runs)
    header = (f"Transfer vs scratch on {base.synthetic_count} synthetic multi-object scenes "
              f"({len(full_split.names['val'])} test scenes), {base.network}, {args.epochs} epochs x "
              f"{args.batches_per_epoch} batches of {base.batch_size} at {base.input_size}px, seeds {args.seeds}; "
              f"transfer = --init {init.name} with --freeze {' '.join(base.freeze)} and --reinit "
              f"{' '.join(base.reinit)}, "
              f"scratch = --init none with everything trained. Command: `"
              + " ".join(["python -m benchmarks.transfer", *(argv or [])]) + "`")
    report = {"config": {**vars(args), "network": base.network, "input_size": base.input_size,
                         "batch_size": base.batch_size}, "runs": runs, "table": table,
              "minutes": (time.perf_counter() - start) / 60}
    (out / "transfer.json").write_text(json.dumps(report, indent=1))
    (out / "transfer.md").write_text(markdown(table, header))
    plot(runs, out / "transfer.png")
    print(markdown(table, header))
    print(f"wrote {out / 'transfer.json'}, {out / 'transfer.md'}, {out / 'transfer.png'} "
          f"({report['minutes']:.1f} min)")
    return report


if __name__ == "__main__":
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()  # before JAX starts: a host device per core, glibc malloc tuned (JAXGRASP_NO_TUNING=1: off)
    main()
