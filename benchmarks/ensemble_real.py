"""The shipped RGB ensemble on real photographs: `python -m benchmarks.ensemble_real` trains the recipe's network
with several seeds, joins them (`train.ensemble`), fits the quality calibration on val and reads test once.

Protocol (fixed before any member trained):
- A by-source split of its own, written before training (`docs/results/real/ensemble/split.json`:
  train/val/test 0.7/0.15/0.15 of the crop set's source photographs, split seed 1; `--split-seed` for
  another). Table 2's split (docs/results/real/split.json) had been read on test many times, and the
  per-image test records of its runs are what suggested an ensemble, so its test could no longer judge one.
- Members: `train.pretrain --recipe cornell-crops --seed S` (cbam-aspp-squeezenet, 18,880 samples each), each
  checkpoint chosen on val. The ensemble averages their maps (`jaxgrasp.models.ensemble`).
- Calibration (`jaxgrasp.calibration`): the isotonic map of the ensemble's top-1 quality, fitted on val (plain
  and --flip-average decoding).
- Test, read once at the end: each member, the ensemble, the ensemble with --flip-average, each with its 95%
  interval over the test photographs (`jaxgrasp.training.intervals`); the expected calibration error before
  and after the val-fitted map.

A member whose run finished is reused (its metrics.jsonl); an interrupted one resumes. Writes
`<out>/result.json`, `<out>/table.md` and `<out>/reliability.png`. `--quick` runs the path on a tiny budget.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shlex
import time

from benchmarks.paper import _quiet, environment, relative, setup_jax
from jaxgrasp.atomic import write_atomically

SEEDS = (0, 1, 2)
DATA = "../shared/data/real/cornell-crops-train"
OUT = "docs/results/real/ensemble"
WORK = "checkpoints/ensemble"
QUICK = ["--epochs", "1", "--batches-per-epoch", "2", "--val-batches", "1", "--input-size", "64"]
QUICK_CROPS = 8


def member_argv(seed: int, split_file: pathlib.Path, work: pathlib.Path, data: str, quick: bool) -> list[str]:
    return ["--recipe", "cornell-crops", "--dataset-path", data, "--network", "cbam-aspp-squeezenet", "--seed",
            str(seed), "--split-file", str(relative(split_file)), "--outdir", str(relative(work)), "--ckpt-name",
            f"seed{seed}.ckpt", "--keep-best", "1", "--resume-or-start", "--no-progress", *(QUICK if quick else [])]


def ensure_split(path: pathlib.Path, data: str, quick: bool, seed: int = 1, say=print) -> None:
    """The split, made once; `quick` keeps the first QUICK_CROPS crops of each part (a path check, not a figure)."""
    if path.exists():
        made_with = json.loads(path.read_text()).get("seed")
        if made_with != seed:
            raise SystemExit(f"{path} was made with split seed {made_with}, not {seed}: pass --split-seed "
                             f"{made_with} or another --out")
        return
    from jaxgrasp.data import open_dataset
    from jaxgrasp.data.splits import make_split

    reader = open_dataset("cornell-crops", data, use_depth=False, use_rgb=True)
    split = make_split(reader, kind="object", fractions={"train": 0.7, "val": 0.15, "test": 0.15}, seed=seed,
                       dataset="cornell-crops")
    path.parent.mkdir(parents=True, exist_ok=True)
    split.save(path)
    if quick:
        stored = json.loads(path.read_text())
        stored["splits"] = {k: v[:QUICK_CROPS] for k, v in stored["splits"].items()}
        stored["counts"] = {k: len(v) for k, v in stored["splits"].items()}
        path.write_text(json.dumps(stored, indent=1))
    counts = json.loads(path.read_text())["counts"]
    say(f"split by source photograph (seed {seed}): {', '.join(f'{k} {v}' for k, v in counts.items())} -> {path}")


def ensure_member(seed: int, split_file: pathlib.Path, work: pathlib.Path, data: str, quick: bool,
                  say=print) -> dict:
    """The member's record: trained now, resumed, or read from a finished run's metrics."""
    from jaxgrasp.commands.pretrain import parse_config

    argv = member_argv(seed, split_file, work, data, quick)
    config = parse_config(argv)
    metrics = config.log_dir / "metrics.jsonl"
    rows = [json.loads(line) for line in metrics.read_text().splitlines()] if metrics.exists() else []
    if not rows or rows[-1]["epoch"] < config.epochs:
        from jaxgrasp.training.loop import fit

        say(f"member seed {seed}: training ({config.epochs * config.batches_per_epoch * config.batch_size} samples): "
            f"python -m train.pretrain {shlex.join(argv)}")
        fit(config, say=_quiet)
        rows = [json.loads(line) for line in metrics.read_text().splitlines()]
    best = max(rows, key=lambda r: r["val_accuracy"])
    return {"seed": seed, "command": "python -m train.pretrain " + shlex.join(argv),
            "checkpoint": str(relative(config.ckpt_dir)), "best_epoch": best["epoch"], "epochs": config.epochs,
            "samples": config.epochs * config.batches_per_epoch * config.batch_size,
            "val_top1": best["val_accuracy"], "seconds": sum(r.get("epoch_seconds", 0.0) for r in rows) or None}


def scored(ckpt, split: str, split_file: pathlib.Path, flip: bool) -> dict:
    """`split` of the checkpoint's own data set (no data-flag overrides: with one, every crop would be scored)."""
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    t0 = time.perf_counter()
    m = evaluate_checkpoint(ckpt, step="best", split=split, split_file=str(split_file), flip_average=flip,
                            say=_quiet)
    keys = ("val_accuracy", "val_top5_accuracy", "val_top1_angle_ok", "val_top1_place_ok", "val_images")
    return {**{k.removeprefix("val_"): m[k] for k in keys if k in m}, "seconds": time.perf_counter() - t0,
            "accuracy_interval": m["val_accuracy_interval"], "interval_groups": m["val_interval_groups"],
            "per_image_top1": [bool(v) for v in m["per_image_top1"]], "per_image_quality": m["per_image_quality"],
            "per_image_name": m["per_image_name"]}


def _found(record: dict):
    import numpy as np

    pairs = [(q, r) for q, r in zip(record["per_image_quality"], record["per_image_top1"]) if q is not None]
    return np.array([q for q, _ in pairs]), np.array([r for _, r in pairs])


def table(result: dict) -> str:
    lines = ["| model | decoding | val top-1 | test top-1 | test 95% interval (by photograph) | test top-5 | "
             "angle right | place right |", "|---|---|---|---|---|---|---|---|"]

    def cells(t: dict) -> str:
        low, high = t["accuracy_interval"]
        return (f"{low:.1%}-{high:.1%} | {t['top5_accuracy']:.1%} | {t['top1_angle_ok']:.1%} | "
                f"{t['top1_place_ok']:.1%} |")

    for m in result["members"]:
        t = result["test"][f"seed{m['seed']}"]
        lines.append(f"| member seed {m['seed']} (epoch {m['best_epoch']}) | plain | {m['val_top1']:.1%} | "
                     f"{t['accuracy']:.1%} | {cells(t)}")
    for kind, label in (("plain", "plain"), ("flip_average", "--flip-average")):
        v, t = result["val"][kind], result["test"][f"ensemble_{kind}"]
        lines.append(f"| **ensemble of {len(result['members'])}** | {label} | {v['accuracy']:.1%} | "
                     f"**{t['accuracy']:.1%}** | {cells(t)}")
    lines += ["", "| decoding | test ECE raw | test ECE calibrated (map fitted on val) |", "|---|---|---|"]
    for kind in ("plain", "flip_average"):
        c = result["calibration"][kind]
        lines.append(f"| {kind} | {c['test_before']['ece']:.3f} | {c['test_after']['ece']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ensemble_real", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="member seeds (default 0 1 2)")
    parser.add_argument("--dataset-path", default=DATA, help="the crop set (default %(default)s)")
    parser.add_argument("--out", default=OUT, help="results folder (default %(default)s)")
    parser.add_argument("--work", default=WORK, help="checkpoints folder (default %(default)s)")
    parser.add_argument("--split-seed", type=int, default=1,
                        help="seed of the by-source split made in <out>/split.json when absent (default 1)")
    parser.add_argument("--quick", action="store_true", help="a tiny budget: the whole path, not a figure")
    args = parser.parse_args(argv)
    out, work = pathlib.Path(args.out).absolute(), pathlib.Path(args.work).absolute()
    setup_jax(work)
    from jaxgrasp.calibration import fit_isotonic, reliability, reliability_figure
    from jaxgrasp.ensemble import join_checkpoints

    split_file = out / "split.json"
    ensure_split(split_file, args.dataset_path, args.quick, args.split_seed)
    members = [ensure_member(s, split_file, work, args.dataset_path, args.quick) for s in args.seeds]
    joined = join_checkpoints([m["checkpoint"] for m in members], work / f"x{len(members)}.ckpt", overwrite=True).out
    print(f"joined {len(members)} members -> {relative(joined)}")
    val = {kind: scored(joined, "val", split_file, kind == "flip_average")
           for kind in ("plain", "flip_average")}
    label = f"top-1 of the ensemble on the val crops of its split ({relative(split_file)})"
    maps = {kind: fit_isotonic(*_found(val[kind]), fitted_on=label + (", --flip-average" if kind != "plain" else ""))
            for kind in val}
    print("val: " + ", ".join(f"{k} {v['accuracy']:.3f}" for k, v in val.items()) + "; now reading test once")
    test = {f"seed{m['seed']}": scored(m["checkpoint"], "test", split_file, False) for m in members}
    for kind in ("plain", "flip_average"):
        test[f"ensemble_{kind}"] = scored(joined, "test", split_file, kind == "flip_average")
    calibration = {}
    for kind, cal in maps.items():
        q, y = _found(test[f"ensemble_{kind}"])
        calibration[kind] = {"map": cal.to_dict(), "test_before": reliability(q, y),
                             "test_after": reliability(cal(q), y)}
    result = {"command": "python -m benchmarks.ensemble_real " + shlex.join(argv or []), "environment": environment(),
              "split": str(relative(split_file)), "members": members, "ensemble": str(relative(joined)),
              "val": val, "test": test, "calibration": calibration}
    out.mkdir(parents=True, exist_ok=True)
    write_atomically(out / "result.json", lambda p: p.write_text(json.dumps(result, indent=1, default=float)))
    write_atomically(out / "table.md", lambda p: p.write_text(table(result)))
    reliability_figure([(f"{kind}, {when}", calibration[kind][f"test_{key}"]) for kind in calibration
                        for when, key in (("raw", "before"), ("calibrated", "after"))], out / "reliability.png",
                       title=f"ensemble of {len(members)}: test top-1 quality against the fraction right (map fitted "
                             "on val)")
    print(table(result))
    print("results: " + ", ".join(str(relative(out / f)) for f in ("result.json", "table.md", "reliability.png")))
    return result


if __name__ == "__main__":
    main()
