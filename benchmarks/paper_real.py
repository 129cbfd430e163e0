"""Table 2 on real photographs: `python -m benchmarks.paper_real` trains the paper's three networks on the
shared Cornell RGB crops and scores each on crops of photographs it never saw.

Protocol (also written into the report): one 3-way split by source photograph (train/val/test 0.7/0.15/0.15,
seed 0; all crops of one `pcdXXXX` photograph in one part), made once and used by every run. Each run is
`python -m train.pretrain --recipe cornell-crops --network NAME --seed K --split-file ...`: the recipe's
18,880 training samples; `fit` keeps the checkpoint with the best 'val' top-1; 'test' is read once, by the
final centre-crop evaluation. Seeds change the initialisation and the batch order, not the split.

Each run writes <out>/results/real/runs/<network>/seed<k>/result.json (and config.json before training, with
the commands that redo it); an existing result.json is reused, so the table can be made in parts (`--network`,
`--seeds`). Once at least one run exists the section is written to <out>/results/real/section.md and placed
in <out>/results.md after the synthetic Table 2 (benchmarks.paper_report keeps it there when it regenerates
the report). About 30-45 minutes a run on 2 cores. `--quick`: a tiny budget for a smoke run (never in docs/).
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

from benchmarks import paper_report
from benchmarks.paper import NETWORKS, _quiet, _test_metrics, environment, relative, setup_jax

FRACTIONS = (0.7, 0.15, 0.15)
SPLIT_SEED = 0
SEEDS = (0, 1)
DATA = "../shared/data/real/cornell-crops-train"
QUICK_FLAGS = ["--epochs", "1", "--batches-per-epoch", "2", "--val-batches", "2", "--input-size", "64"]
QUICK_OUT = "checkpoints/paper-real-quick"
BEGIN, END = "<!-- real-crops table 2: begin -->", "<!-- real-crops table 2: end -->"


def split_path(out: pathlib.Path) -> pathlib.Path:
    return out / "results" / "real" / "split.json"


def run_dir(out: pathlib.Path, network: str, seed: int) -> pathlib.Path:
    return out / "results" / "real" / "runs" / network / f"seed{seed}"


def ensure_split(out: pathlib.Path, data: str, say=print) -> pathlib.Path:
    """The by-source split every run uses (made once, kept while the file exists)."""
    from jaxgrasp.data import open_dataset
    from jaxgrasp.data.splits import make_split

    path = split_path(out)
    if not path.exists():
        reader = open_dataset("cornell-crops", data, use_depth=False, use_rgb=True)
        split = make_split(reader, kind="object", fractions=FRACTIONS, seed=SPLIT_SEED, dataset="cornell-crops")
        split.save(path)
        say("split by source photograph: " + ", ".join(f"{k} {len(v)}" for k, v in split.names.items())
            + f" crops -> {path}")
    return path


def pretrain_argv(network: str, seed: int, out: pathlib.Path, work: pathlib.Path, data: str,
                  quick: bool) -> list[str]:
    """The train.pretrain flags of one run: the recipe, the network, the seed, the shared split."""
    return ["--recipe", "cornell-crops", "--dataset-path", data, "--network", network, "--seed", str(seed),
            "--split-file", str(relative(split_path(out))), "--outdir", str(relative(work / network)),
            "--ckpt-name", f"seed{seed}.ckpt", "--keep-best", "1", "--no-resume", "--no-progress",
            *(QUICK_FLAGS if quick else [])]


def ensure_run(network: str, seed: int, out: pathlib.Path, work: pathlib.Path, data: str, *, quick: bool,
               force: bool, say=print) -> dict:
    from jaxgrasp.commands.pretrain import parse_config

    path = run_dir(out, network, seed) / "result.json"
    if path.exists() and not force:
        say(f"{network} seed {seed}: done before, reusing {path}")
        return json.loads(path.read_text())
    argv = pretrain_argv(network, seed, out, work, data, quick)
    config = parse_config(argv)
    for stale in (config.ckpt_dir, config.log_dir):  # an interrupted run restarts from scratch
        shutil.rmtree(stale, ignore_errors=True)
    ckpt = shlex.quote(str(relative(config.ckpt_dir)))
    commands = ["python -m train.pretrain " + shlex.join(argv),
                f"python -m train.evaluate --ckpt {ckpt} --split test --split-file {shlex.quote(config.split_file)}"]
    path.parent.mkdir(parents=True, exist_ok=True)
    (path.parent / "config.json").write_text(json.dumps(
        {"network": network, "seed": seed, "config": dataclasses.asdict(config), "commands": commands}, indent=1)
        + "\n")
    say(f"{network} seed {seed}: training ({config.epochs * config.batches_per_epoch * config.batch_size} "
        f"samples) ...")
    from jaxgrasp.training.loop import fit

    result = fit(config, say=_quiet)
    rows = [json.loads(line) for line in (result.log_dir / "metrics.jsonl").read_text().splitlines()]
    test = _test_metrics(result.ckpt_dir, config.split_file)
    record = {"network": network, "seed": seed, "samples": config.epochs * config.batches_per_epoch * config.batch_size,
              "best_step": result.best_step, "best_val_accuracy": result.best_accuracy, "seconds": result.seconds,
              "train_images_per_s": result.train_images_per_s, "top_k": config.top_k,
              "checkpoint": str(relative(result.ckpt_dir)), "curve": rows, "test": test}
    path.write_text(json.dumps(record, indent=1, default=float) + "\n")
    say(f"{network} seed {seed}: {result.seconds / 60:.1f} min, {result.train_images_per_s:.1f} images/s, best "
        f"val top-1 {result.best_accuracy:.3f}, test top-1 {test['val_accuracy']:.3f}")
    return record


def rescore(path: pathlib.Path, split_file: str, say=print) -> dict:
    """Score a finished run's chosen checkpoint again on val and test with today's decoder (the checkpoint
    stays the one val chose when it ran). The first figures stay in the record under '*_before': test is
    then read twice, and the report says so."""
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    record = json.loads(path.read_text())
    record.setdefault("test_before", record["test"])
    record.setdefault("best_val_accuracy_before", record["best_val_accuracy"])
    val = evaluate_checkpoint(record["checkpoint"], step="best", split="val", split_file=split_file, say=_quiet)
    record["best_val_accuracy"] = val["val_accuracy"]
    record["test"] = _test_metrics(record["checkpoint"], split_file)
    record["rescored"] = time.strftime("%Y-%m-%d")
    path.write_text(json.dumps(record, indent=1, default=float) + "\n")
    say(f"{record['network']} seed {record['seed']}: rescored, val top-1 {record['best_val_accuracy_before']:.3f} -> "
        f"{record['best_val_accuracy']:.3f}, test top-1 {record['test_before']['val_accuracy']:.3f} -> "
        f"{record['test']['val_accuracy']:.3f}")
    return record


def load_results(out: pathlib.Path) -> dict[str, list[dict]]:
    runs = sorted((out / "results" / "real" / "runs").glob("*/seed*/result.json"))
    results: dict[str, list[dict]] = {}
    for path in runs:
        record = json.loads(path.read_text())
        results.setdefault(record["network"], []).append(record)
    return {n: results[n] for n in NETWORKS if n in results}


# ---------------------------------------------------------------------------------------------- report
def rows(results: dict[str, list[dict]]) -> list[dict]:
    stat = paper_report.stat
    out = []
    for network, runs in results.items():
        k = runs[0]["top_k"]
        test = [r["test"] for r in runs]
        out.append({"network": network, "seeds": [r["seed"] for r in runs], "k": k,
                    "top1": stat(t["val_accuracy"] for t in test),
                    "topk": stat(t[f"val_top{k}_accuracy"] for t in test),
                    "angle_ok": stat(t["val_top1_angle_ok"] for t in test),
                    "place_ok": stat(t["val_top1_place_ok"] for t in test),
                    "best_val": stat(r["best_val_accuracy"] for r in runs),
                    "samples": runs[0]["samples"], "minutes": stat(r["seconds"] / 60 for r in runs),
                    "images_per_s": stat(epoch_rate(r) for r in runs)})
    return out


def epoch_rate(run: dict) -> float:
    """Training images/s of the fastest epoch (as timeit takes the fastest repeat): a run that was paused or
    shared the cores for most of its epochs still reports what it does alone."""
    seconds = [row["epoch_seconds"] for row in run["curve"] if row.get("epoch_seconds")]
    if not seconds:
        return run["train_images_per_s"]
    return run["samples"] / len(run["curve"]) / min(seconds)


def orderings(table: list[dict]) -> list[dict]:
    """The paper's single-object orderings, where both networks of a claim have runs."""
    by = {r["network"]: r["top1"] for r in table}
    claims = [("CBAM-ASPP-SqueezeNet beats SqueezeNet", "cbam-aspp-squeezenet", "squeezenet"),
              ("CBAM-ASPP-SqueezeNet beats CBAM-SqueezeNet", "cbam-aspp-squeezenet", "cbam-squeezenet"),
              ("CBAM-SqueezeNet beats SqueezeNet", "cbam-squeezenet", "squeezenet")]
    return [paper_report.compare(f"{claim} on real crops (test top-1)", by[a], by[b])
            for claim, a, b in claims if a in by and b in by]


def section(results: dict[str, list[dict]], split: dict, env: dict, quick: bool) -> str:
    pct = paper_report.pct
    table = rows(results)
    counts = {k: len(v) for k, v in split["splits"].items()}
    k = table[0]["k"]
    body = [[r["network"], ", ".join(map(str, r["seeds"])), pct(r["top1"]), pct(r["topk"]), pct(r["angle_ok"]),
             pct(r["place_ok"]), pct(r["best_val"]), f"{r['samples']:,}", f"{r['minutes']['mean']:.1f}",
             f"{r['images_per_s']['mean']:.1f}"] for r in table]
    missing = [f"{n} seed {s}" for n in NETWORKS for s in SEEDS
               if not any(s in r["seeds"] for r in table if r["network"] == n)]
    lines = [BEGIN, "## Table 2 on real photographs: Cornell RGB crops (test split, by source photograph)", "",
             *([("**Quick smoke run: the numbers are meaningless.**"), ""] if quick else []),
             (f"Made by `python -m benchmarks.paper_real` ({env['cpu_model']}, {env['cores']} cores). The shared "
              f"crops split once by source photograph, train/val/test {'/'.join(f'{f:g}' for f in FRACTIONS)} "
              f"(seed {SPLIT_SEED}): train {counts['train']}, val {counts['val']}, test {counts['test']} crops, "
              "no photograph in two parts. Every run is `train.pretrain --recipe cornell-crops` with the network "
              "and seed changed; the checkpoint is chosen on val, test is read once (centre crop). The angle and "
              "place columns say why the top-1 grasps fail (evaluate's `top1_angle_ok`, `top1_place_ok`). "
              "min/run is the wall time, with any time the run was paused or shared the cores; images/s is "
              "its fastest epoch's."), "",
             *paper_report._table(["network", "seeds", "test top-1 %", f"test top-{k} %", "angle right %",
                                   "place right %", "val top-1 % (chosen ckpt)", "samples", "min/run",
                                   "train images/s (fastest epoch)"], body), ""]
    if missing:
        lines += [f"Not run yet: {', '.join(missing)} (`python -m benchmarks.paper_real` makes them).", ""]
    again = [r for runs in results.values() for r in runs if "test_before" in r]
    if again:
        before = statistics.mean(r["test_before"]["val_accuracy"] for r in again)
        after = statistics.mean(r["test"]["val_accuracy"] for r in again)
        lines += [f"Rescored (`--rescore`, {max(r['rescored'] for r in again)}): {len(again)} run(s) scored again "
                  f"with today's decoder, same checkpoints, so their test split was read twice. Their mean test "
                  f"top-1 was {100 * before:.1f}% before, {100 * after:.1f}% now.", ""]
    items = orderings(table)
    lines += ["Which of the paper's single-object orderings hold on real photographs (means over seeds):", "",
              *([paper_report._ordering_line(c) for c in items] or ["- none yet: fewer than two networks ran"]), END]
    return "\n".join(lines) + "\n"


def place_section(results_md: pathlib.Path, text: str) -> None:
    """Put the section into results.md: in place of an earlier one, else after the synthetic Table 2."""
    doc = results_md.read_text() if results_md.exists() else ""
    if BEGIN in doc and END in doc:
        before, rest = doc.split(BEGIN, 1)
        doc = before + text.rstrip("\n") + rest.split(END, 1)[1]
    else:
        parts = doc.split("\n## Table 3", 1)
        doc = (parts[0].rstrip("\n") + "\n\n" + text + ("\n## Table 3" + parts[1] if len(parts) > 1 else ""))
    results_md.write_text(doc)


# ------------------------------------------------------------------------------------------------- CLI
def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.paper_real", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None, help=f"report folder (default: docs; {QUICK_OUT} with --quick)")
    p.add_argument("--work", default=None, help="checkpoints (default: checkpoints/paper-real, or <out>/work)")
    p.add_argument("--dataset-path", default=DATA, help="the crops (Chu et al. 2018 layout)")
    p.add_argument("--network", action="append", choices=NETWORKS, default=None, help="only this network "
                                                                                      "(repeatable)")
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    p.add_argument("--quick", action="store_true", help="a tiny budget: a smoke run of the whole path")
    p.add_argument("--force", action="store_true", help="redo the selected runs even if their results exist")
    p.add_argument("--rescore", action="store_true", help="score the selected finished runs' chosen checkpoints "
                                                           "again with today's decoder (no training)")
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    out = relative(args.out or (QUICK_OUT if args.quick else "docs"))
    work = relative(args.work or (out / "work" if out != pathlib.Path("docs") else "checkpoints/paper-real"))
    if not pathlib.Path(args.dataset_path).is_dir():
        raise SystemExit(f"{args.dataset_path}: no such folder (the shared Cornell crops; --dataset-path)")
    setup_jax(work)
    say = functools.partial(print, flush=True)
    networks = args.network or list(NETWORKS)
    say(f"real-crop Table 2 -> {out / 'results.md'} (checkpoints in {work}): {len(networks)} network(s) x "
        f"{len(args.seeds)} seed(s), about {0 if args.quick else 40 * len(networks) * len(args.seeds)} min on 2 cores")
    ensure_split(out, args.dataset_path, say=say)
    start, done, total = time.perf_counter(), 0, len(networks) * len(args.seeds)
    for network in networks:
        for seed in args.seeds:
            done += 1
            finished = run_dir(out, network, seed) / "result.json"
            if args.rescore:
                if finished.exists():
                    rescore(finished, str(split_path(out)), say=lambda msg, d=done: say(f"[{d}/{total}] {msg}"))
                else:
                    say(f"[{done}/{total}] {network} seed {seed}: not run yet, nothing to rescore")
                continue
            ensure_run(network, seed, out, work, args.dataset_path, quick=args.quick, force=args.force,
                       say=lambda msg, d=done: say(f"[{d}/{total}] {msg}"))
    results = load_results(out)
    text = section(results, json.loads(split_path(out).read_text()), environment(), args.quick)
    (out / "results" / "real" / "section.md").write_text(text)
    place_section(out / "results.md", text)
    say(f"wrote {out / 'results.md'} and {out / 'results' / 'real' / 'section.md'} "
        f"({(time.perf_counter() - start) / 60:.1f} min)")
    return {"rows": rows(results), "orderings": orderings(rows(results))}


if __name__ == "__main__":
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()
    main(sys.argv[1:])
