"""The paper's tables and figures, regenerated: `python -m benchmarks.paper` writes docs/results.md.

Reproduces, on this project's data (synthetic by default), what Zhao et al. 2023 (Sensors 23(13):5826)
report: Table 1 (parameters and size of squeezenet, cbam-squeezenet, cbam-aspp-squeezenet), Table 2
(single object: test top-1 accuracy, mean ± std over seeds, and batch-1 inference images/s), Table 3 (multi
object after transfer from each network's own single-object checkpoint: object-level top-1/top-k and
single-grasp accuracy), Figure 12 (validation curves of cbam-squeezenet vs cbam-aspp-squeezenet; multi-object
curves with vs without transfer) and the angle-as-class head against the regression head; then says, from the
numbers, which of the paper's orderings held. Every network is trained with one recipe, train.pretrain's
defaults (its head included: `TrainConfig.head`); the head comparison retrains cbam-aspp-squeezenet with the
other head and nothing else changed.

Protocol (also written at the top of the report): one 3-way split per data set by scene (single 0.7/0.15/
0.15, multi 0.6/0.15/0.25, seed 0, the same for every run); `fit` trains on 'train' and keeps the checkpoint
with the best 'val' single-grasp top-1 ('best'); 'test' is read only by the final `evaluate_checkpoint(...,
split='test')` with image-centre crops (the label-centred GG-CNN crop is one extra, marked column).

Resuming: every (cell, seed) run writes <out>/results/runs/<cell>/seed<k>/result.json (and config.json before
training); an existing result.json is reused, so an interrupted report continues where it stopped. `--force`
redoes the selected cells, `--cell NAME` runs only those cells (print the list with --list). Checkpoints go to
--work (default checkpoints/paper, ignored by git), not next to the report.

`--quick`: a tiny budget (64 px, 2 epochs x 2 batches, one seed, a dozen scenes) that still writes the whole
report structure (by default to checkpoints/paper-quick, never over docs/), for tests/test_paper.py. Compiles
dominate such a run: a persistent XLA cache in --work
(or JAX_COMPILATION_CACHE_DIR) lets the seeds and evaluations of one network, and later invocations, reuse them.
(Lowering XLA's CPU optimisation level compiles faster but made cbam-squeezenet's loss NaN, so it is not used.)
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import pathlib
import shutil
import sys
import time
from dataclasses import dataclass

from jaxgrasp.training.config import TrainConfig  # no JAX import: --help stays instant

NETWORKS = ("squeezenet", "cbam-squeezenet", "cbam-aspp-squeezenet")
ASPP = "cbam-aspp-squeezenet"
HEADS = ("classification", "regression")
RECIPE_HEAD = TrainConfig.head  # the recipe's (train.pretrain's default)
RECIPE_HEAD_FEATURES = TrainConfig.head_features  # conv10's width in the recipe
OTHER_HEAD = next(h for h in HEADS if h != RECIPE_HEAD)
# TrainConfig fields left out of the recipe fingerprint that keeps one report folder to one recipe: where
# things go, how a run is shown, and what the Budget or the cell sets anyway.
NOT_RECIPE = ("cache_dir", "outdir", "ckpt_name", "logdir", "resume", "progress", "dataset_path", "split_file",
              "num_workers", "seed", "epochs", "batches_per_epoch", "input_size", "batch_size", "val_batches",
              "synthetic_count", "synthetic_seed", "split")
# Known training rates on 2 cores at 128 px, batch 4 (train.pretrain: 8.2-8.7 images/s in the epochs of
# checkpoints/cornell.logs; fine-tuning with the backbone frozen: about 33-37), and a per-run overhead
# (compiles, validation each epoch, checkpoints, two test evaluations): the estimate the report prints next
# to the measured time.
RATE_FULL, RATE_FROZEN, OVERHEAD_S = 8.5, 33.0, 60.0
QUICK_OUT = "checkpoints/paper-quick"  # ignored by git, like every run's checkpoints


@dataclass(frozen=True)
class Budget:
    """What the report costs: epochs and batches per training stage, input size, seeds, data set sizes."""

    epochs: int = 10
    batches_per_epoch: int = 50
    multi_epochs: int = 10
    multi_batches_per_epoch: int = 30
    batch_size: int = 4
    input_size: int = 128
    val_batches: int = 50
    seeds: tuple[int, ...] = (0, 1, 2)
    single_count: int = 300
    multi_count: int = 60
    single_fractions: tuple[float, float, float] = (0.7, 0.15, 0.15)
    multi_fractions: tuple[float, float, float] = (0.6, 0.15, 0.25)
    split_seed: int = 0
    synthetic_seed: int = 0
    speed_repeats: int = 30

    def validate(self) -> Budget:
        for name in ("epochs", "batches_per_epoch", "multi_epochs", "multi_batches_per_epoch", "batch_size",
                     "input_size", "val_batches", "single_count", "multi_count", "speed_repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"Budget.{name} must be >= 1, got {getattr(self, name)}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"Budget.seeds must be distinct and not empty, got {self.seeds}")
        for name in ("single_fractions", "multi_fractions"):
            fr = getattr(self, name)
            if len(fr) != 3 or min(fr) <= 0 or abs(sum(fr) - 1) > 1e-6:
                raise ValueError(f"Budget.{name}: three fractions > 0 (train, val, test) summing to 1, got {fr}")
        return self

    def estimated_minutes(self) -> float:
        """From the known rates (module constants), for the cells of `CELLS`."""
        single = self.epochs * self.batches_per_epoch * self.batch_size
        multi = self.multi_epochs * self.multi_batches_per_epoch * self.batch_size
        per_seed = (4 * single / RATE_FULL + 3 * multi / RATE_FROZEN + multi / RATE_FULL + 8 * OVERHEAD_S)
        return per_seed * len(self.seeds) / 60


FULL = Budget()
QUICK = Budget(epochs=2, batches_per_epoch=2, multi_epochs=2, multi_batches_per_epoch=2, input_size=64,
               val_batches=2, seeds=(0,), single_count=12, multi_count=8, speed_repeats=3)


@dataclass(frozen=True)
class Cell:
    """One row of a table: a network trained on one data set with one head and start, over the seeds."""

    name: str
    data: str  # 'single' or 'multi'
    network: str
    head: str = RECIPE_HEAD
    init: str = "none"  # multi only: 'transfer' (from single-<network>, same seed) or 'none' (from scratch)

    @property
    def source(self) -> str | None:
        return f"single-{self.network}" if self.init == "transfer" else None


CELLS = tuple([Cell(f"single-{n}", "single", n) for n in NETWORKS]
              + [Cell(f"single-{ASPP}-{OTHER_HEAD}", "single", ASPP, head=OTHER_HEAD)]
              + [Cell(f"multi-{n}", "multi", n, init="transfer") for n in NETWORKS]
              + [Cell(f"multi-{ASPP}-scratch", "multi", ASPP, init="none")])
CELL_BY_NAME = {c.name: c for c in CELLS}


@dataclass(frozen=True)
class Paths:
    out: pathlib.Path  # the report folder: results.md, figures/, results/
    work: pathlib.Path  # checkpoints and training logs
    cache_dir: str  # synthetic data sets

    @property
    def results(self) -> pathlib.Path:
        return self.out / "results"

    @property
    def figures(self) -> pathlib.Path:
        return self.out / "figures"

    def split_file(self, data: str) -> pathlib.Path:
        return self.results / "splits" / f"{data}.json"

    def run_dir(self, cell: str, seed: int) -> pathlib.Path:
        return self.results / "runs" / cell / f"seed{seed}"


def _quiet(*_args, **_kw):
    pass


def relative(path: pathlib.Path) -> pathlib.Path:
    """`path` relative to the working directory when inside it, so the saved configs and commands do not
    name this checkout."""
    path = pathlib.Path(path).absolute()
    try:
        return path.relative_to(pathlib.Path.cwd())
    except ValueError:
        return path


# ------------------------------------------------------------------------------------------- configs
def data_config(budget: Budget, paths: Paths, data: str):
    """The TrainConfig fields that pick a data set (the defaults of train.pretrain / train.finetune)."""
    multi = data == "multi"
    fractions = budget.multi_fractions if multi else budget.single_fractions
    return TrainConfig(synthetic_multi=multi, synthetic_count=budget.multi_count if multi else budget.single_count,
                       synthetic_seed=budget.synthetic_seed, cache_dir=paths.cache_dir, split=fractions[0],
                       input_size=budget.input_size, progress=False)


def run_config(cell: Cell, seed: int, budget: Budget, paths: Paths):
    """train.pretrain's defaults (single) or train.finetune's (multi) with the budget, split file and seed."""
    common = {"batch_size": budget.batch_size, "input_size": budget.input_size, "val_batches": budget.val_batches,
              "seed": seed, "split_file": str(paths.split_file(cell.data)), "outdir": str(paths.work / cell.name),
              "ckpt_name": f"seed{seed}.ckpt", "logdir": None, "keep_best": 1, "resume": False, "progress": False,
              "cache_dir": paths.cache_dir, "synthetic_seed": budget.synthetic_seed, "network": cell.network,
              "head": cell.head}
    if cell.data == "single":
        return dataclasses.replace(TrainConfig(), epochs=budget.epochs, batches_per_epoch=budget.batches_per_epoch,
                                   synthetic_count=budget.single_count, split=budget.single_fractions[0],
                                   **common).validate()
    from jaxgrasp.commands.finetune import parse_config

    init = str(relative(source_config(cell, seed, budget, paths).ckpt_dir)) if cell.source else "none"
    base = parse_config(["--init", init])
    # Transfer follows the paper: the whole backbone frozen (train.finetune's own default leaves fire8, fire9
    # and cbam2 trainable). From scratch everything trains, whatever the defaults say for --init none.
    extra = {"freeze": ("backbone",)} if cell.source else {"freeze": (), "reinit": ()}
    return dataclasses.replace(base, epochs=budget.multi_epochs, batches_per_epoch=budget.multi_batches_per_epoch,
                               synthetic_count=budget.multi_count, split=budget.multi_fractions[0],
                               **common, **extra).validate()


def source_config(cell: Cell, seed: int, budget: Budget, paths: Paths):
    return run_config(CELL_BY_NAME[cell.source], seed, budget, paths)


def command_flags(config, defaults: dict | None = None) -> list[str]:
    """The flags that turn an entry point's defaults into `config` (its TrainConfig)."""
    out = []
    for f in dataclasses.fields(TrainConfig):
        value, default = getattr(config, f.name), (defaults or {}).get(f.name, f.default)
        if value == default:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            out.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, tuple):
            out += [flag, *(value or ("none",))]
        else:
            out += [flag, "none" if value is None else str(value)]
    return out


def train_commands(cell: Cell, config) -> list[str]:
    """Equivalent train.* commands for one run: training, then the two test evaluations."""
    import shlex

    if cell.data == "single":
        train = "python -m train.pretrain " + shlex.join(command_flags(config))
    else:
        from jaxgrasp.commands.finetune import FINETUNE_DEFAULTS

        flags = command_flags(config, {**FINETUNE_DEFAULTS, "network": object(), "head": object()})
        train = "python -m train.finetune " + shlex.join(flags)
    ev = f"python -m train.evaluate --ckpt {shlex.quote(str(relative(config.ckpt_dir)))} --split test " \
         f"--split-file {shlex.quote(config.split_file)}"
    return [train, ev, ev + " --crop label-centre"]


# --------------------------------------------------------------------------------------------- splits
def ensure_split(data: str, budget: Budget, paths: Paths, *, force: bool, say=print) -> pathlib.Path:
    """The data set's 3-way scene split file (made once; kept while it exists unless `force`)."""
    from jaxgrasp.data.splits import make_split
    from jaxgrasp.training.data import dataset_and_split

    path = paths.split_file(data)
    if path.exists() and not force:
        return path
    reader, _ = dataset_and_split(data_config(budget, paths, data), say=say)
    fractions = budget.multi_fractions if data == "multi" else budget.single_fractions
    split = make_split(reader, kind="image", fractions=fractions, seed=budget.split_seed, dataset="cornell")
    split.save(path)
    say(f"split {data}: " + ", ".join(f"{k} {len(v)}" for k, v in split.names.items()) + f" scenes -> {path}")
    return path


def check_budget(budget: Budget, quick: bool, paths: Paths, *, force: bool) -> None:
    """Refuse to mix runs of two budgets, or of two recipes (train.pretrain's defaults), in one report folder
    (unless --force, which redoes them)."""
    path = paths.results / "budget.json"
    recipe = {k: v for k, v in dataclasses.asdict(TrainConfig()).items() if k not in NOT_RECIPE}
    recipe["split_kind"] = TrainConfig().split_by  # what the runs do (None means the data set's default)
    current = json.loads(json.dumps({"quick": quick, **dataclasses.asdict(budget), "recipe": recipe}))
    if path.exists() and not force:
        stored = json.loads(path.read_text())
        # A TrainConfig field added since the runs were made is the same recipe while it has its default
        # (a new flag's default keeps the old behaviour); a changed default is not.
        stored["recipe"] = {**current["recipe"], **stored.get("recipe", {})}
        if stored != current:
            changed = sorted(k for k in current if stored.get(k) != current[k])
            changed += sorted(f"recipe.{k}" for k in current["recipe"]
                              if stored["recipe"].get(k) != current["recipe"][k])
            raise SystemExit(f"{path}: the runs in {paths.out} were made with another budget or recipe "
                             f"({', '.join(c for c in changed if c != 'recipe')} differ); pass --force to redo them, "
                             "or another --out")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(current, indent=1) + "\n")


# ----------------------------------------------------------------------------------------------- runs
def has_best_checkpoint(ckpt_dir: pathlib.Path) -> bool:
    from jaxgrasp.checkpoint import CheckpointStore

    if not ckpt_dir.is_dir():
        return False
    with CheckpointStore(ckpt_dir, read_only=True) as store:
        return store.best_step() is not None


def _test_metrics(ckpt_dir, split_file: str, **overrides) -> dict:
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    return evaluate_checkpoint(ckpt_dir, step="best", split="test", split_file=split_file, say=_quiet, **overrides)


def train_and_test(cell: Cell, seed: int, budget: Budget, paths: Paths) -> dict:
    """One run: fit on train (checkpoint chosen on val), then score the best checkpoint on test."""
    from jaxgrasp.training.loop import fit

    config = run_config(cell, seed, budget, paths)
    for stale in (config.ckpt_dir, config.log_dir):  # an interrupted run restarts from scratch
        shutil.rmtree(stale, ignore_errors=True)
    run_dir = paths.run_dir(cell.name, seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(paths.split_file(cell.data), run_dir.parent / "split.json")
    (run_dir / "config.json").write_text(json.dumps(
        {"cell": dataclasses.asdict(cell), "seed": seed, "config": dataclasses.asdict(config),
         "commands": train_commands(cell, config)}, indent=1) + "\n")
    result = fit(config, say=_quiet)
    rows = [json.loads(line) for line in (result.log_dir / "metrics.jsonl").read_text().splitlines()]
    test = _test_metrics(result.ckpt_dir, config.split_file)
    label_centre = _test_metrics(result.ckpt_dir, config.split_file, crop="label-centre")
    return {"cell": cell.name, "seed": seed, "network": cell.network, "head": cell.head, "data": cell.data,
            "init": cell.init, "top_k": config.top_k, "best_step": result.best_step,
            "best_val_accuracy": result.best_accuracy, "seconds": result.seconds,
            "train_images_per_s": result.train_images_per_s, "checkpoint": str(relative(result.ckpt_dir)),
            "curve": rows, "test": test, "test_label_centre": label_centre}


def ensure_run(cell: Cell, seed: int, budget: Budget, paths: Paths, *, force: bool, say=print,
               label: str = "") -> dict:
    """The run's result: read when its result.json exists (unless `force`), else trained and scored. A
    transfer run first makes sure its source checkpoint exists (retraining the source if it was deleted)."""
    path = paths.run_dir(cell.name, seed) / "result.json"
    if path.exists() and not force:
        say(f"{label}{cell.name} seed {seed}: done before, reusing {path.relative_to(paths.out)}")
        return json.loads(path.read_text())
    if cell.source:
        src = CELL_BY_NAME[cell.source]
        if not has_best_checkpoint(source_config(cell, seed, budget, paths).ckpt_dir):
            say(f"{label}{cell.name} seed {seed}: its source {src.name} has no checkpoint in {paths.work}, "
                "training it first")
            ensure_run(src, seed, budget, paths, force=True, say=say, label=label)
    say(f"{label}{cell.name} seed {seed}: training ...")
    record = train_and_test(cell, seed, budget, paths)
    path.write_text(json.dumps(record, indent=1, default=float) + "\n")
    top = "val_object_accuracy" if cell.data == "multi" else "val_accuracy"
    say(f"{label}{cell.name} seed {seed}: {record['seconds'] / 60:.1f} min, best val top-1 "
        f"{record['best_val_accuracy']:.3f} (step {record['best_step']}), test {top[4:]} "
        f"{record['test'].get(top, float('nan')):.3f}")
    return record


def run_cells(cells: list[Cell], budget: Budget, paths: Paths, *, force: bool, say=print,
              rerun: dict | None = None) -> dict[str, list[dict]]:
    """Every seed of every cell, cell by cell (single-object cells first: transfer starts from them); after
    each cell, the command that reruns it alone (`rerun`)."""
    order = sorted(cells, key=lambda c: c.data != "single")
    total, done = len(order) * len(budget.seeds), 0
    results: dict[str, list[dict]] = {}
    for cell in order:
        start = time.perf_counter()
        for seed in budget.seeds:
            done += 1
            results.setdefault(cell.name, []).append(
                ensure_run(cell, seed, budget, paths, force=force, say=say, label=f"[{done}/{total}] "))
        say(f"cell {cell.name}: {len(budget.seeds)} seed(s) ready ({(time.perf_counter() - start) / 60:.1f} min)"
            + (f"; rerun alone: {rerun[cell.name]}" if rerun else ""))
    return results


def load_results(budget: Budget, paths: Paths) -> tuple[dict[str, list[dict]], list[str]]:
    """All runs' results on disk, and the (cell, seed) runs that have none."""
    results, missing = {}, []
    for cell in CELLS:
        for seed in budget.seeds:
            path = paths.run_dir(cell.name, seed) / "result.json"
            if path.exists():
                results.setdefault(cell.name, []).append(json.loads(path.read_text()))
            else:
                missing.append(f"{cell.name} seed {seed}")
    return results, missing


# ------------------------------------------------------------------------------------ params and speed
PUBLISHED_HEAD_FEATURES = 4  # the paper's and the authors' SqueezeNet: conv10 of 4 channels
PUBLISHED = "regression, conv10 of 4 (as published)"


def parameter_rows(input_size: int) -> list[dict]:
    """Table 1: unique and per-call (torchsummary) parameter counts and float32 sizes, from
    jaxgrasp.models.params (abstract variables: nothing is compiled)."""
    from jaxgrasp import models
    from jaxgrasp.models.params import param_table

    rows = []
    cases = [(n, h, RECIPE_HEAD_FEATURES, h) for h in (RECIPE_HEAD, OTHER_HEAD) for n in NETWORKS]
    cases += [(n, "regression", PUBLISHED_HEAD_FEATURES, PUBLISHED) for n in NETWORKS]
    for name, head, features, label in cases:
        model = models.build(name, head=head, head_features=features)
        table = param_table(model, models.abstract_variables(model), (input_size, input_size))
        rows.append({"network": name, "head": label, "unique": table.unique_total, "per_call": table.per_call_total,
                     "mb_float32": table.unique_total * 4 / 1e6,
                     "torchsummary_mb": table.per_call_total * 4 / 1024 ** 2})
    return rows


def inference_speed(budget: Budget) -> list[dict]:
    """Batch-1 jit forward (eval mode) of each single-object cell's network (depth input, its head) at the
    working size, the networks timed in turn (benchmarks._common.interleaved) in this process. Random weights
    (`models.random_variables`): speed does not depend on them, and the report can be regenerated from the
    results without the checkpoints."""
    import jax
    import numpy as np

    from benchmarks._common import interleaved, stats_ms
    from jaxgrasp import models

    fns, names = {}, {}
    for cell in (c for c in CELLS if c.data == "single"):
        model = models.build(cell.network, in_channels=1, head=cell.head, head_features=RECIPE_HEAD_FEATURES)
        variables = jax.device_put(models.random_variables(model, 0))
        x = jax.device_put(np.zeros((1, budget.input_size, budget.input_size, model.in_channels), np.float32))
        forward = jax.jit(lambda v, inp, m=model: m.apply(v, inp, train=False))
        fns[cell.name] = (lambda f=forward, v=variables, inp=x: jax.block_until_ready(f(v, inp)))
        names[cell.name] = cell
    times = interleaved(fns, repeats=budget.speed_repeats, warmup=2)
    rows = []
    for name, seconds in times.items():
        stats = stats_ms(seconds)
        rows.append({"cell": name, "network": names[name].network, "head": names[name].head,
                     "input_size": budget.input_size, **stats, "images_per_s": 1e3 / stats["median_ms"]})
    return rows


def recipe_summary(paths: Paths, seed: int) -> dict:
    """The recipe's fields the report's protocol names: train.pretrain's defaults, and what train.finetune's
    gave the transfer runs (read from a run's saved config)."""
    ran = json.loads((paths.run_dir(f"multi-{ASPP}", seed) / "config.json").read_text())["config"]
    c = TrainConfig()
    return {"head": c.head, "loss": c.loss, "grasp_weight": c.grasp_weight, "lr": c.lr, "lr_schedule": c.lr_schedule,
            "warmup_steps": c.warmup_steps, "rotate": c.rotate, "flip": c.flip, "zoom": c.zoom,
            "crop_size": c.crop_size, "optimiser": "AdamW" if c.weight_decay > 0 else "Adam",
            "finetune_freeze": list(ran["freeze"]), "finetune_reinit": list(ran["reinit"]),
            "finetune_top_k": ran["top_k"], "top_k": c.top_k}


def environment() -> dict:
    import jax
    import jaxlib

    from benchmarks._common import _cpu_model
    from jaxgrasp.runtime import cpu_count

    dev = jax.devices()[0]
    return {"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "cores": cpu_count(),
            "cpu_model": _cpu_model(), "jax": jax.__version__, "jaxlib": jaxlib.__version__,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}


# ------------------------------------------------------------------------------------------------ CLI
def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m benchmarks.paper", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=None, help="report folder: results.md, figures/, results/ (default: docs; "
                                               f"{QUICK_OUT} with --quick)")
    p.add_argument("--work", default=None, help="checkpoints and training logs (default: checkpoints/paper "
                                                "for docs, else <out>/work)")
    p.add_argument("--cache-dir", default=None, help="synthetic data cache (default: TrainConfig's, env "
                                                     "JAXGRASP_CACHE)")
    p.add_argument("--quick", action="store_true", help="tiny budget (minutes): a smoke run of the whole report")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="override the budget's seeds")
    p.add_argument("--cell", action="append", default=None, choices=sorted(CELL_BY_NAME),
                   help="run only this cell (repeatable); the report is written once every run exists")
    p.add_argument("--force", action="store_true", help="redo the selected cells' runs even if their results exist")
    p.add_argument("--list", action="store_true", help="list the cells and exit")
    return p.parse_args(argv)


def setup_jax(work: pathlib.Path) -> None:
    """A persistent XLA cache (the seeds and evaluations of one network compile the same programs) unless
    JAX_COMPILATION_CACHE_DIR already names one."""
    import jax

    if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        jax.config.update("jax_compilation_cache_dir", str(work / "xla-cache"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def make_paths(args) -> Paths:
    out = relative(args.out or (QUICK_OUT if args.quick else "docs"))
    work = relative(args.work or (out / "work" if out != pathlib.Path("docs") else "checkpoints/paper"))
    return Paths(out=out, work=work, cache_dir=str(args.cache_dir or TrainConfig.cache_dir))


def rerun_command(cell: str, args) -> str:
    """The invocation that retrains and rescores one cell (all its seeds) with this run's options."""
    import shlex

    parts = ["python", "-m", "benchmarks.paper"]
    for flag, value in (("--out", args.out), ("--work", args.work),
                        ("--cache-dir", args.cache_dir)):
        if value:
            parts += [flag, value]
    if args.quick:
        parts.append("--quick")
    if args.seeds:
        parts += ["--seeds", *map(str, args.seeds)]
    return shlex.join(parts + ["--cell", cell, "--force"])


def main(argv=None) -> dict | None:
    args = parse_args(argv)
    if args.list:
        for c in CELLS:
            print(f"{c.name}: {c.data}-object, {c.network}, {c.head} head"
                  + (f", init {c.source or 'none'}" if c.data == "multi" else ""))
        return None
    budget = QUICK if args.quick else FULL
    if args.seeds:
        budget = dataclasses.replace(budget, seeds=tuple(args.seeds))
    budget.validate()
    paths = make_paths(args)
    setup_jax(paths.work)
    start = time.perf_counter()
    cells = [CELL_BY_NAME[n] for n in args.cell] if args.cell else list(CELLS)
    print(f"paper report -> {paths.out} (checkpoints in {paths.work}); {len(cells)} cell(s) x "
          f"{len(budget.seeds)} seed(s); all cells of this budget: about {budget.estimated_minutes():.0f} min on 2 "
          "cores (estimated from known rates)", flush=True)
    check_budget(budget, args.quick, paths, force=args.force and not args.cell)
    for data in ("single", "multi"):
        ensure_split(data, budget, paths, force=args.force and not args.cell)
    say = functools.partial(print, flush=True)
    rerun = {c.name: rerun_command(c.name, args) for c in CELLS}
    run_cells(cells, budget, paths, force=args.force, say=say, rerun=rerun)
    results, missing = load_results(budget, paths)
    if missing:
        print(f"report not written: {len(missing)} run(s) have no results yet ({', '.join(missing[:4])}"
              f"{', ...' if len(missing) > 4 else ''}); run without --cell to make them")
        return None
    from benchmarks import paper_report

    report = paper_report.Inputs(
        budget=dataclasses.asdict(budget), quick=args.quick, results=results,
        params=parameter_rows(budget.input_size), speed=inference_speed(budget), environment=environment(),
        splits={d: json.loads(paths.split_file(d).read_text()) for d in ("single", "multi")},
        recipe=recipe_summary(paths, budget.seeds[0]), rerun=rerun, command=" ".join(["python -m benchmarks.paper"]
                                                                                   + list(argv or sys.argv[1:])),
        estimated_minutes=budget.estimated_minutes(), out=paths.out)
    written = paper_report.write(report)
    print(f"wrote {', '.join(str(p) for p in written)} ({(time.perf_counter() - start) / 60:.1f} min)")
    return {"written": [str(p) for p in written], "summary": paper_report.summary(report)}


if __name__ == "__main__":
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()  # before JAX starts: a host device per core, glibc malloc tuned (JAXGRASP_NO_TUNING=1: off)
    main()
