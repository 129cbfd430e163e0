"""How few real photographs does transfer need? `python -m benchmarks.learning_curve` trains on the crops of k
source photographs, for several k, in three arms, and scores every run on one by-source test split.

Protocol:
- The split of Table 2 on real crops (docs/results/real/split.json: train/val/test 0.7/0.15/0.15 by source
  photograph). Run (k, seed) trains on the crops of the first k photographs of the train part in an order
  shuffled by the seed (nested: the photographs of k=8 are among those of k=32 for one seed; another seed is
  another subset and another init), chooses its checkpoint on val, and reads test once.
- Arms: `scratch` (train.pretrain --recipe cornell-crops); `synthetic-early` (the same, from a network
  pretrained on the project's synthetic RGB scenes, the paper's recipe: backbone frozen up to fire7, a new
  head); `synthetic-all` (the same pretraining, nothing frozen, a new head). The pretraining is one run,
  `train.pretrain --use-rgb --no-use-depth` at its default budget (10 epochs x 130 batches of 4 = 5,200
  synthetic scenes, 128 px input), shared by both transfer arms and seeds.
- Budget: the same number of training samples in every run, whatever k and arm (`--epochs` x
  `--batches-per-epoch` x 8; default 5 x 59 x 8 = 2,360, 1.4 passes over the whole train part): the arms
  compare at equal compute, and a small k sees its photographs more often. A budget has its own folder
  (`<out>/samples-N`), so budgets never mix.

The pretraining is `<work>/synthetic-rgb.ckpt`, kept for every budget. Each run writes
`<out>/samples-N/runs/<arm>/k<k>/seed<s>/result.json` (config.json with the commands first);
a finished run is reused, an interrupted one restarts. After every run the table (`table.md`) and the PNG
(`learning-curve.png`: test top-1 against k on a log axis, one line per arm, each seed's point shown) are
written again from whatever has finished. `--quick` runs the whole path on a tiny budget (not in docs/).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import pathlib
import shlex
import shutil
import statistics
import sys
import time

from benchmarks.paper import _quiet, _test_metrics, environment, relative, setup_jax
from jaxgrasp.atomic import write_atomically

ARMS = ("scratch", "synthetic-early", "synthetic-all")
KS = (8, 32, 128, "all")
SEEDS = (0, 1)
DATA = "../shared/data/real/cornell-crops-train"
SPLIT = "docs/results/real/split.json"
OUT = "docs/results/real/learning-curve"
WORK = "checkpoints/learning-curve"
BATCH = 8
FREEZE = {"scratch": None, "synthetic-early": ["early"], "synthetic-all": ["none"]}
PRETRAIN = ["--use-rgb", "--no-use-depth", "--input-size", "128"]
QUICK = {"pretrain": ["--epochs", "1", "--batches-per-epoch", "2", "--synthetic-count", "8", "--input-size", "64",
                      "--batch-size", "2"],
         "run": ["--input-size", "64", "--val-batches", "2"]}


@dataclasses.dataclass(frozen=True)
class Budget:
    epochs: int
    batches_per_epoch: int

    @property
    def samples(self) -> int:
        return self.epochs * self.batches_per_epoch * BATCH


def source_of(name: str) -> str:
    from benchmarks.quality_calibration import source_of as of

    return of(name)


def subset_split(split: dict, k: int | str, seed: int) -> dict:
    """The split of run (k, seed): the train crops of k photographs (nested in k for one seed), val and test
    as they are."""
    train = split["splits"]["train"]
    sources = sorted({source_of(n) for n in train})
    import numpy as np

    order = [sources[i] for i in np.random.default_rng(seed).permutation(len(sources))]
    chosen = set(order if k == "all" else order[:int(k)])
    if k != "all" and int(k) > len(sources):
        raise SystemExit(f"k={k}: the train part has only {len(sources)} source photographs")
    names = {"train": [n for n in train if source_of(n) in chosen], "val": split["splits"]["val"],
             "test": split["splits"]["test"]}
    return dict(split, splits=names, counts={p: len(v) for p, v in names.items()}, subset={
        "k": len(chosen), "seed": seed, "sources": sorted(chosen)})


def pretrained_dir(work: pathlib.Path) -> pathlib.Path:
    return work / "synthetic-rgb.ckpt"


def ensure_pretraining(work: pathlib.Path, quick: bool, say=print) -> pathlib.Path:
    """The synthetic RGB network both transfer arms start from (resumed if interrupted)."""
    from jaxgrasp.commands.pretrain import parse_config
    from jaxgrasp.training.loop import fit

    argv = [*PRETRAIN, "--outdir", str(relative(work)), "--ckpt-name", pretrained_dir(work).name, "--resume-or-start",
            "--no-progress", *(QUICK["pretrain"] if quick else [])]
    done = work / "synthetic-rgb.done.json"
    if done.exists():
        return pretrained_dir(work)
    config = parse_config(argv)
    say(f"pretraining on synthetic RGB scenes ({config.epochs * config.batches_per_epoch * config.batch_size} "
        f"samples): python -m train.pretrain {shlex.join(argv)}")
    result = fit(config, say=_quiet)
    done.write_text(json.dumps({"command": "python -m train.pretrain " + shlex.join(argv), "seconds": result.seconds,
                                "best_val_accuracy": result.best_accuracy,
                                "samples": config.epochs * config.batches_per_epoch * config.batch_size}, indent=1))
    say(f"pretrained: {result.seconds / 60:.1f} min, synthetic val top-1 {result.best_accuracy:.3f}")
    return pretrained_dir(work)


def run_argv(arm: str, k, seed: int, split_file: pathlib.Path, root: pathlib.Path, work: pathlib.Path, data: str,
             budget: Budget, quick: bool) -> tuple[str, list[str]]:
    """(command, flags) of one run: train.pretrain with the recipe, or train.finetune with the same data flags."""
    data_flags = ["--dataset", "cornell-crops", "--dataset-path", data, "--use-rgb", "--no-use-depth",
                  "--crop-size", "224", "--input-size", "128", "--batch-size", str(BATCH), "--val-batches", "44",
                  "--epochs", str(budget.epochs), "--batches-per-epoch", str(budget.batches_per_epoch),
                  "--seed", str(seed), "--split-file", str(relative(split_file)),
                  "--outdir", str(relative(work / arm / f"k{k}")), "--ckpt-name", f"seed{seed}.ckpt",
                  "--keep-best", "1", "--no-progress", *(QUICK["run"] if quick else [])]
    if arm == "scratch":
        return "pretrain", ["--recipe", "cornell-crops", *data_flags]
    return "finetune", [*data_flags, "--split", "0.7", "--top-k", "5", "--init", str(relative(pretrained_dir(root))),
                        "--freeze", *FREEZE[arm], "--reinit", "head"]


def ensure_run(arm: str, k, seed: int, split: dict, folder: pathlib.Path, root: pathlib.Path, work: pathlib.Path,
               data: str, budget: Budget, quick: bool, say=print) -> dict:
    from jaxgrasp.training.loop import fit

    run = folder / "runs" / arm / f"k{k}" / f"seed{seed}"
    path = run / "result.json"
    if path.exists():
        say(f"{arm} k={k} seed {seed}: done before, reusing {path}")
        return json.loads(path.read_text())
    run.mkdir(parents=True, exist_ok=True)
    split_file = run / "split.json"
    subset = subset_split(split, k, seed)
    split_file.write_text(json.dumps(subset, indent=1))
    command, argv = run_argv(arm, k, seed, split_file, root, work, data, budget, quick)
    init = None
    if command == "pretrain":
        from jaxgrasp.commands.pretrain import parse_config

        config = parse_config(argv)
    else:
        from jaxgrasp.commands.finetune import parse

        config, init = parse(argv)
    for stale in (config.ckpt_dir, config.log_dir):  # an interrupted run restarts from scratch
        shutil.rmtree(stale, ignore_errors=True)
    (run / "config.json").write_text(json.dumps({"arm": arm, "k": k, "seed": seed, "config": dataclasses.asdict(config),
                                                 "commands": [f"python -m train.{command} " + shlex.join(argv)]},
                                                indent=1, default=str) + "\n")
    say(f"{arm} k={k} seed {seed}: training on {subset['counts']['train']} crops of {subset['subset']['k']} "
        f"photographs ({budget.samples} samples) ...")
    result = fit(config, init=init, say=_quiet)
    test = _test_metrics(result.ckpt_dir, str(split_file))
    record = {"arm": arm, "k": k, "sources": subset["subset"]["k"], "crops": subset["counts"]["train"], "seed": seed,
              "samples": budget.samples, "seconds": result.seconds, "best_step": result.best_step,
              "best_val_accuracy": result.best_accuracy, "train_images_per_s": result.train_images_per_s,
              "test_top1": test["val_accuracy"], "test_top5": test.get("val_top5_accuracy"),
              "test_images": test["val_images"], "checkpoint": str(relative(result.ckpt_dir))}
    path.write_text(json.dumps(record, indent=1, default=float) + "\n")
    say(f"{arm} k={k} seed {seed}: {result.seconds / 60:.1f} min, val top-1 {result.best_accuracy:.3f}, test top-1 "
        f"{record['test_top1']:.3f}")
    return record


def load(folder: pathlib.Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((folder / "runs").glob("*/k*/seed*/result.json"))]


def table(records: list[dict], budget: Budget, env: dict, quick: bool) -> str:
    ks = sorted({r["sources"] for r in records})
    lines = ["# Learning curve on real crops: test top-1 against the number of training photographs", "",
             *(["**Quick smoke run: the numbers are meaningless.**", ""] if quick else []),
             f"Made by `python -m benchmarks.learning_curve --epochs {budget.epochs} --batches-per-epoch "
             f"{budget.batches_per_epoch}` ({env['cpu_model']}, {env['cores']} cores): {budget.samples:,} training "
             "samples a run in every arm and k; checkpoint chosen on val, test (356 crops of 89 photographs) read "
             "once. Cells: mean test top-1 % over the seeds that finished (each seed's figure in brackets).", "",
             "| k photographs (crops) | " + " | ".join(ARMS) + " |", "|---|" + "---|" * len(ARMS)]
    for k in ks:
        crops = sorted({r["crops"] for r in records if r["sources"] == k})
        cells = []
        for arm in ARMS:
            got = sorted((r for r in records if r["sources"] == k and r["arm"] == arm), key=lambda r: r["seed"])
            values = [100 * r["test_top1"] for r in got]
            seeds = ", ".join(f"s{r['seed']} {v:.1f}" for r, v in zip(got, values))
            cells.append(f"{statistics.mean(values):.1f} ({seeds})" if got else "not run")
        lines.append(f"| {k} ({'/'.join(map(str, crops))}) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(records: list[dict], out: pathlib.Path, budget: Budget) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for arm, colour in zip(ARMS, ("tab:grey", "tab:blue", "tab:orange")):
        got = [r for r in records if r["arm"] == arm]
        if not got:
            continue
        ks = sorted({r["sources"] for r in got})
        means = [statistics.mean(100 * r["test_top1"] for r in got if r["sources"] == k) for k in ks]
        ax.plot(ks, means, "-", color=colour, label=arm)
        ax.plot([r["sources"] for r in got], [100 * r["test_top1"] for r in got], "o", color=colour, ms=4)
    ax.set_xscale("log")
    ks = sorted({r["sources"] for r in records})
    ax.set_xticks(ks, [str(k) for k in ks])
    ax.minorticks_off()
    ax.set(xlabel="training source photographs k (4 crops each)", ylabel="test top-1 % (rectangle metric)",
           title=f"real crops, {budget.samples:,} samples a run (dots: seeds)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    write_atomically(out, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))  # two seed processes may draw at once
    plt.close(fig)
    return out


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.learning_curve", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None, help=f"report folder (default: {OUT}; <work>/report with --quick)")
    p.add_argument("--work", default=WORK, help="checkpoints (default: %(default)s)")
    p.add_argument("--dataset-path", default=DATA, help="the crops (default: %(default)s)")
    p.add_argument("--split-file", default=SPLIT, help="the 3-way by-source split (default: %(default)s)")
    p.add_argument("--arms", nargs="+", choices=ARMS, default=list(ARMS))
    p.add_argument("--ks", nargs="+", default=[str(k) for k in KS], help="photograph counts, or all")
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--epochs", type=int, default=5, help="epochs a run (default: %(default)s)")
    p.add_argument("--batches-per-epoch", type=int, default=59, help="batches of 8 an epoch (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="a tiny budget: a smoke run of the whole path")
    return p.parse_args(argv)


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    budget = Budget(1, 2) if args.quick else Budget(args.epochs, args.batches_per_epoch)
    root = relative(pathlib.Path(args.work))
    work = root / f"samples-{budget.samples}"
    folder = relative(pathlib.Path(args.out or (pathlib.Path(args.work) / "report" if args.quick else OUT))
                      / f"samples-{budget.samples}")
    if not pathlib.Path(args.dataset_path).is_dir():
        raise SystemExit(f"{args.dataset_path}: no such folder (the shared Cornell crops; --dataset-path)")
    split = json.loads(pathlib.Path(args.split_file).read_text())
    setup_jax(work)
    say = functools.partial(print, flush=True)
    ks = [k if k == "all" else int(k) for k in args.ks]
    say(f"learning curve -> {folder} (checkpoints in {work}): arms {', '.join(args.arms)}, k {ks}, seeds "
        f"{args.seeds}, {budget.samples:,} samples a run")
    if any(a != "scratch" for a in args.arms):
        ensure_pretraining(root, args.quick, say=say)
    start, env = time.perf_counter(), environment()
    for seed in args.seeds:
        for k in ks:
            for arm in args.arms:
                ensure_run(arm, k, seed, split, folder, root, work, args.dataset_path, budget, args.quick, say=say)
                records = load(folder)
                text = table(records, budget, env, args.quick)
                write_atomically(folder / "table.md", lambda tmp, t=text: tmp.write_text(t))
                figure(records, folder / "learning-curve.png", budget)
    say(f"wrote {folder / 'table.md'} and {folder / 'learning-curve.png'} ({(time.perf_counter() - start) / 60:.1f} "
        "min)")
    return load(folder)


if __name__ == "__main__":
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()
    main(sys.argv[1:])
