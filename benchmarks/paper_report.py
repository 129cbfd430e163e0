"""The paper report from the runs' results: statistics, the paper's orderings, markdown and figures.

Free of JAX so it can be tested on made-up results. `write(inputs)` writes <out>/results.md,
<out>/results/summary.json and the PNGs under <out>/figures/; everything in them is computed here from
`Inputs` (nothing is typed by hand).
"""

from __future__ import annotations

import datetime
import json
import pathlib
from dataclasses import dataclass

import numpy as np

from benchmarks.transfer import epochs_to_fraction

NETWORKS = ("squeezenet", "cbam-squeezenet", "cbam-aspp-squeezenet")
ASPP = "cbam-aspp-squeezenet"
LABEL_CENTRE_MARK = "†"


@dataclass(frozen=True)
class Inputs:
    budget: dict
    quick: bool
    results: dict  # cell name -> list of per-seed result records (benchmarks.paper.train_and_test)
    params: list  # benchmarks.paper.parameter_rows
    speed: list  # benchmarks.paper.inference_speed
    environment: dict
    splits: dict  # 'single' / 'multi' -> split file JSON
    recipe: dict  # benchmarks.paper.recipe_summary
    rerun: dict  # cell name -> command
    command: str
    estimated_minutes: float
    out: pathlib.Path


# ------------------------------------------------------------------------------------------ statistics
def stat(values) -> dict:
    """Mean and sample standard deviation (0 for one value) over seeds."""
    v = np.asarray([float(x) for x in values], np.float64)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0, "n": len(v),
            "values": v.tolist()}


def pct(s: dict) -> str:
    return f"{100 * s['mean']:.1f} ± {100 * s['std']:.1f}"


def _test(runs: list[dict], key: str, which: str = "test") -> dict:
    return stat(r[which][key] for r in runs)


def _topk(run: dict, objects: bool = False) -> str:
    return f"val_object_top{run['top_k']}_accuracy" if objects else f"val_top{run['top_k']}_accuracy"


def single_row(cell: str, runs: list[dict], speed: dict | None) -> dict:
    k = runs[0]["top_k"]
    return {"cell": cell, "network": runs[0]["network"], "head": runs[0]["head"], "seeds": len(runs),
            "top1": _test(runs, "val_accuracy"), "topk": _test(runs, _topk(runs[0])), "k": k,
            "top1_label_centre": _test(runs, "val_accuracy", "test_label_centre"),
            "best_val": stat(r["best_val_accuracy"] for r in runs),
            "epochs_to_95": stat(epochs_to_fraction([row["val_accuracy"] for row in r["curve"]]) for r in runs),
            "images_per_s": None if speed is None else speed["images_per_s"],
            "minutes": stat(r["seconds"] / 60 for r in runs)}


def multi_row(cell: str, runs: list[dict]) -> dict:
    k = runs[0]["top_k"]
    curves = [[row["val_object_accuracy"] for row in r["curve"]] for r in runs]
    return {"cell": cell, "network": runs[0]["network"], "init": runs[0]["init"], "seeds": len(runs), "k": k,
            "object_top1": _test(runs, "val_object_accuracy"), "object_topk": _test(runs, _topk(runs[0], True)),
            "single_top1": _test(runs, "val_accuracy"), "scene_top1": _test(runs, "val_scene_accuracy"),
            "object_top1_label_centre": _test(runs, "val_object_accuracy", "test_label_centre"),
            "epochs_to_95": stat(epochs_to_fraction(c) for c in curves),
            "final_val_object_top1": stat(c[-1] for c in curves),
            "minutes": stat(r["seconds"] / 60 for r in runs)}


def compare(claim: str, a: dict, b: dict, *, higher_is_better: bool = True, unit: str = "pp") -> dict:
    """Whether a beats b (means), by how much, and whether the gap exceeds the seeds' spread (sum of stds)."""
    diff = a["mean"] - b["mean"]
    better = diff > 0 if higher_is_better else diff < 0
    held = "held" if better else ("tie" if diff == 0 else "did not hold")
    n = min(a["n"], b["n"])
    spread = a["std"] + b["std"]
    if n < 2:
        note = "one seed: no spread to compare with"
    else:
        note = f"{'beyond' if abs(diff) > spread else 'within'} the seed spread (sum of stds {_fmt(spread, unit)})"
    return {"claim": claim, "held": held, "a": a["mean"], "b": b["mean"], "diff": diff, "spread": spread,
            "seeds": n, "note": note, "unit": unit}


def _fmt(x: float, unit: str) -> str:
    return f"{100 * x:.1f} pp" if unit == "pp" else f"{x:.1f} {unit}"


def summary(inputs: Inputs) -> dict:
    """Every table's numbers and the orderings, as JSON-ready dicts."""
    res = inputs.results
    speed = {s["cell"]: s for s in inputs.speed}
    single = [single_row(f"single-{n}", res[f"single-{n}"], speed.get(f"single-{n}")) for n in NETWORKS]
    head_cell = next(name for name in res if name.startswith(f"single-{ASPP}-"))
    head = sorted([single[-1], single_row(head_cell, res[head_cell], speed.get(head_cell))],
                  key=lambda r: r["head"])  # classification, regression
    multi = [multi_row(f"multi-{n}", res[f"multi-{n}"]) for n in NETWORKS]
    scratch = multi_row(f"multi-{ASPP}-scratch", res[f"multi-{ASPP}-scratch"])
    by = {r["network"]: r for r in single}
    mby = {r["network"]: r for r in multi}
    orderings = [
        compare("CBAM-ASPP-SqueezeNet beats SqueezeNet on single objects (test top-1)",
                by[ASPP]["top1"], by["squeezenet"]["top1"]),
        compare("CBAM-ASPP-SqueezeNet beats SqueezeNet on multiple objects (test object top-1, after transfer)",
                mby[ASPP]["object_top1"], mby["squeezenet"]["object_top1"]),
        compare("CBAM-ASPP-SqueezeNet beats CBAM-SqueezeNet on single objects (test top-1; Figure 12)",
                by[ASPP]["top1"], by["cbam-squeezenet"]["top1"]),
        compare("CBAM-SqueezeNet beats SqueezeNet on single objects (test top-1)",
                by["cbam-squeezenet"]["top1"], by["squeezenet"]["top1"]),
        compare("Transfer converges faster (epochs to 95% of the final validation object top-1, "
                "CBAM-ASPP-SqueezeNet)", mby[ASPP]["epochs_to_95"], scratch["epochs_to_95"],
                higher_is_better=False, unit="epochs"),
        compare("Transfer ends higher (test object top-1 of the checkpoint chosen on validation, "
                "CBAM-ASPP-SqueezeNet)", mby[ASPP]["object_top1"], scratch["object_top1"]),
    ]
    if min(mby[ASPP]["final_val_object_top1"]["mean"], scratch["final_val_object_top1"]["mean"]) == 0:
        orderings[4]["note"] += ("; a curve that ends at 0 reaches 95% of it at epoch 1, so this comparison "
                                 "means nothing here")
    extra = [compare("The angle-as-class head beats the regression head (single objects, test top-1, "
                     "CBAM-ASPP-SqueezeNet)", head[0]["top1"], head[1]["top1"])]
    return {"table1": inputs.params, "table2": single, "table3": multi, "scratch": scratch, "head": head,
            "orderings": orderings, "other_comparisons": extra, "speed": inputs.speed,
            "train_minutes_total": float(sum(r["seconds"] for runs in res.values() for r in runs) / 60)}


# ---------------------------------------------------------------------------------------------- figures
def _curves(runs: list[dict], key: str) -> np.ndarray:
    n = min(len(r["curve"]) for r in runs)
    return np.asarray([[row[key] for row in r["curve"][:n]] for r in runs], np.float64)


def _band(ax, runs: list[dict], key: str, label: str, color: str, style: str = "-") -> None:
    c = _curves(runs, key)
    epochs = np.arange(1, c.shape[1] + 1)
    ax.plot(epochs, c.mean(0), style, color=color, label=f"{label} (mean of {len(runs)})")
    if len(runs) > 1:
        ax.fill_between(epochs, c.min(0), c.max(0), color=color, alpha=0.2, lw=0)


def plot_figure12(res: dict, path: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    pairs = [("single-cbam-squeezenet", "CBAM-SqueezeNet", "tab:orange"), (f"single-{ASPP}", "CBAM-ASPP-SqueezeNet",
                                                                            "tab:blue")]
    for cell, label, color in pairs:
        _band(axes[0], res[cell], "val_accuracy", label, color)
        _band(axes[1], res[cell], "val_loss", label, color)
    _band(axes[2], res[f"multi-{ASPP}"], "val_object_accuracy", "transfer", "tab:blue")
    _band(axes[2], res[f"multi-{ASPP}-scratch"], "val_object_accuracy", "--init none", "tab:red", "--")
    titles = ["(a) single object: validation top-1", "(b) single object: validation loss",
              "(c) multi object, CBAM-ASPP: validation object top-1"]
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_heads(res: dict, path: pathlib.Path) -> pathlib.Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    labels = {"regression": ("regression (cos/sin 2θ)", "tab:blue", "-"),
              "classification": ("angle as class", "tab:green", "--")}
    for name in (n for n in res if n.startswith(f"single-{ASPP}")):
        label, color, style = labels[res[name][0]["head"]]
        _band(ax, res[name], "val_accuracy", label, color, style)
    ax.set_title("CBAM-ASPP-SqueezeNet, single object: validation top-1", fontsize=10)
    ax.set_xlabel("epoch")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------- markdown
def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(r) + " |" for r in rows]


def _split_line(name: str, split: dict) -> str:
    counts = split["counts"]
    fr = "/".join(f"{split['fractions'][k]:g}" for k in ("train", "val", "test"))
    return (f"{name}: {sum(counts.values())} scenes, {fr} → train {counts['train']}, val {counts['val']}, "
            f"test {counts['test']} (seed {split['seed']}, one image per scene, so the image-wise split is by scene)")


def recipe_text(r: dict) -> str:
    return (f"{r['head']} head, {r['loss']} loss with grasp-pixel weight {r['grasp_weight']:g}, {r['optimiser']} "
            f"{r['lr']:g} ({r['lr_schedule']}, {r['warmup_steps']} warm-up steps), rotations {r['rotate']}, "
            f"flips {'on' if r['flip'] else 'off'}, zoom {r['zoom']:g}, {r['crop_size']} px centre crop of the "
            f"640x480 frame, top-k = {r['top_k']}")


def protocol(inputs: Inputs, s: dict) -> list[str]:
    b, env = inputs.budget, inputs.environment
    single_imgs = b["epochs"] * b["batches_per_epoch"] * b["batch_size"]
    multi_imgs = b["multi_epochs"] * b["multi_batches_per_epoch"] * b["batch_size"]
    lines = [
        "## Protocol", "",
        (f"- Data: the synthetic Cornell-layout sets of `jaxgrasp.data.synthetic` (generator seed "
        f"{b['synthetic_seed']}): single object and multi object (3-6 objects per scene)."),
        ("- Splits by scene, one file per data set, the same for every run and seed "
        "(`results/splits/`, copied into every cell's folder):"),
        f"  - {_split_line('single', inputs.splits['single'])}",
        f"  - {_split_line('multi', inputs.splits['multi'])}",
        (f"- Training (Table 2, head comparison): one recipe, `train.pretrain`'s defaults "
         f"({recipe_text(inputs.recipe)}) "
        "with the budget below: "
        f"{b['epochs']} epochs x {b['batches_per_epoch']} batches of {b['batch_size']} at {b['input_size']} px "
        f"({single_imgs} training images per run)."),
        ("- Transfer (Table 3): `train.finetune`'s defaults (frozen: "
        f"{', '.join(inputs.recipe['finetune_freeze'])}, with its BatchNorms; re-initialised: "
        f"{', '.join(inputs.recipe['finetune_reinit'])}; top-k = {inputs.recipe['finetune_top_k']}) from each "
        "network's own single-object checkpoint of the same seed, "
        f"{b['multi_epochs']} epochs x {b['multi_batches_per_epoch']} batches of {b['batch_size']} "
        f"({multi_imgs} images per run). The `--init none` arm trains everything from a fresh init on the same "
        "budget."),
        ("- Model selection on validation only: the checkpoint with the best validation single-grasp top-1 "
        "('best'). The test part is read by nothing but the final `evaluate_checkpoint(..., split='test')`."),
        ("- Test crops: the image centre (label-free). The label-centred GG-CNN crop, which places the crop using "
        f"the labels, appears only in the columns marked {LABEL_CENTRE_MARK}."),
        (f"- Seeds: {', '.join(map(str, b['seeds']))} (initialisation and augmentation); cells give mean ± sample "
        "std over seeds, accuracies in %."),
        ("- Accuracy: rectangle metric (IoU > 0.25, angle within 30°) of the top-1 (top-k) decoded grasps; "
        "object-level success: each object's best grasp (`jaxgrasp.training.evaluate`)."),
        f"- Budget{' (QUICK smoke run: the numbers mean nothing)' if inputs.quick else ''} "
        "(`benchmarks.paper.Budget`): " + ", ".join(f"{k} {_value(v)}" for k, v in b.items()) + ".",
        (f"- Time: {s['train_minutes_total']:.1f} min of runs measured (sum over runs, possibly over several "
        f"invocations); {inputs.estimated_minutes:.0f} min estimated for this budget on 2 cores from the known "
        "training rates (`benchmarks.paper.RATE_FULL`, `RATE_FROZEN`, `OVERHEAD_S`)."),
        f"- Machine: {env['device']}, {env['cores']} cores ({env['cpu_model']}), jax {env['jax']}"
        + (f", XLA_FLAGS `{env['xla_flags']}`" if env.get("xla_flags") else "") + ".",
    ]
    return lines


def _value(v) -> str:
    if isinstance(v, (list, tuple)):
        sep = "/" if any(isinstance(x, float) for x in v) else ","
        return sep.join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
    return str(v)


def table1(rows: list[dict]) -> list[str]:
    body = [[r["network"], r["head"], f"{r['unique']:,}",
             f"{r['per_call']:,}", f"{r['mb_float32']:.3f}", f"{r['torchsummary_mb']:.2f}"] for r in rows]
    return ["## Table 1: parameters", "",
            *_table(["network", "head", "parameters (unique)", "parameters (torchsummary, per call)",
                     "size MB (unique x 4 B / 10^6)", "torchsummary 'Params size (MB)' (per call x 4 B / 2^20)"],
                    body), "",
            ("torchsummary counts a module once per call, so CBAM's shared MLP (applied to the average- and the "
            "max-pooled features) counts twice (`jaxgrasp.models.params`). One depth input channel; the first "
             "three rows have the recipe's head, the trained one; conv10 has the recipe's `--head-features` "
             "channels (`TrainConfig.head_features`). The last three rows are the architecture as published "
             "(conv10 of 4 channels, regression head): the paper's 209,176 for SqueezeNet and 226,332 (per call) "
             "for CBAM-SqueezeNet.")]


def table2(rows: list[dict], size: int, speed: list[dict]) -> list[str]:
    k = rows[0]["k"]
    body = [[r["network"], str(r["seeds"]), pct(r["top1"]), pct(r["topk"]), pct(r["best_val"]),
             "—" if r["images_per_s"] is None else f"{r['images_per_s']:.1f}", pct(r["top1_label_centre"]),
             f"{r['minutes']['mean']:.1f}"] for r in rows]
    return ["## Table 2: single object (test split)", "",
            *_table(["network", "seeds", "test top-1 %", f"test top-{k} %", "val top-1 % (chosen ckpt)",
                     f"images/s (batch 1, jit, {size} px)", f"test top-1 % {LABEL_CENTRE_MARK}", "min/run"], body),
            "", f"{LABEL_CENTRE_MARK} label-centred crop (GG-CNN's; uses the labels to place the crop). Images/s: "
            "the batch-1 jit forward (eval mode, random weights) of each network, the networks timed in turn in "
            "this run of the report (median; "
            + ", ".join(f"{r['network']} {r['median_ms']:.1f} ms" for r in speed) + ")."]


def table3(rows: list[dict], scratch: dict) -> list[str]:
    k = rows[0]["k"]
    body = [[r["network"] + (" (`--init none`)" if r["init"] == "none" else ""), str(r["seeds"]),
             pct(r["object_top1"]), pct(r["object_topk"]), pct(r["single_top1"]), pct(r["scene_top1"]),
             pct(r["object_top1_label_centre"]), f"{r['minutes']['mean']:.1f}"] for r in rows + [scratch]]
    return ["## Table 3: multi object after transfer (test split)", "",
            *_table(["network", "seeds", "object top-1 %", f"object top-{k} %", "single-grasp top-1 %",
                     "all objects of a scene (top-1) %", f"object top-1 % {LABEL_CENTRE_MARK}", "min/run"], body),
            "", ("Each network starts from its own single-object checkpoint (Table 2, same seed); the last row is "
            "the same budget from scratch, for Figure 12 (c).")]


def figure12(multi: dict, scratch: dict) -> list[str]:
    e_t, e_s = multi["epochs_to_95"], scratch["epochs_to_95"]
    return ["## Figure 12: learning curves", "", "![Figure 12](figures/fig12.png)", "",
            ("(a), (b): validation top-1 and loss per epoch, single object; (c): validation object top-1 per "
            "epoch, multi object, CBAM-ASPP-SqueezeNet with and without transfer (mean over seeds, band: min-max)."),
            (f"Epochs to 95% of the final validation object top-1: transfer {e_t['mean']:.1f} ± {e_t['std']:.1f}, "
            f"`--init none` {e_s['mean']:.1f} ± {e_s['std']:.1f}; final validation object top-1: transfer "
            f"{pct(multi['final_val_object_top1'])} %, `--init none` {pct(scratch['final_val_object_top1'])} %.")]


def heads(rows: list[dict], extra: list[dict]) -> list[str]:
    k = rows[0]["k"]
    body = [[r["head"], str(r["seeds"]), pct(r["top1"]), pct(r["topk"]), pct(r["best_val"]),
             pct(r["top1_label_centre"]), f"{r['epochs_to_95']['mean']:.1f}",
             "—" if r["images_per_s"] is None else f"{r['images_per_s']:.1f}"] for r in rows]
    return ["## Angle as class vs regression (CBAM-ASPP-SqueezeNet, single object, test split)", "",
            "The same recipe and budget with the other head (`--head`); the row with the recipe's head is Table 2's.",
            "",
            *_table(["head", "seeds", "test top-1 %", f"test top-{k} %", "val top-1 % (chosen ckpt)",
                     f"test top-1 % {LABEL_CENTRE_MARK}", "epochs to 95% of final val top-1", "images/s"], body),
            "", "![heads](figures/heads.png)", "", *[_ordering_line(c) for c in extra]]


def _ordering_line(c: dict) -> str:
    if c["unit"] == "pp":
        what = f"{100 * c['a']:.1f} % vs {100 * c['b']:.1f} %, difference {100 * c['diff']:+.1f} pp"
    else:
        what = f"{c['a']:.1f} vs {c['b']:.1f} {c['unit']}, difference {c['diff']:+.1f} {c['unit']}"
    return f"- **{c['held']}**: {c['claim']}: {what}; {c['note']}."


def orderings(items: list[dict]) -> list[str]:
    held = sum(c["held"] == "held" for c in items)
    return ["## Which of the paper's orderings held", "",
            f"{held} of {len(items)} held on these runs (means over seeds, test split unless said otherwise):", "",
            *[_ordering_line(c) for c in items]]


def cells(inputs: Inputs) -> list[str]:
    body = []
    for name, command in inputs.rerun.items():
        runs = inputs.results[name]
        body.append([f"`{name}`", runs[0]["data"], runs[0]["network"], runs[0]["head"],
                     runs[0]["init"] if runs[0]["data"] == "multi" else "—", f"`results/runs/{name}/`", f"`{command}`"])
    return ["## Cells and how to rerun one", "",
            ("Each run's folder holds `config.json` (its full TrainConfig and the equivalent `train.pretrain` / "
            "`train.finetune` and `train.evaluate --split test` commands), `result.json` (per-epoch curve, test "
            "metrics) and the cell's `split.json`."), "",
            *_table(["cell", "data", "network", "head", "init", "runs", "rerun (retrains all seeds)"], body)]


def real_crops(out: pathlib.Path) -> list[str]:
    """The real-photograph Table 2 (benchmarks.paper_real) beside the synthetic one, when it has been made."""
    path = pathlib.Path(out) / "results" / "real" / "section.md"
    return path.read_text().rstrip("\n").split("\n") if path.exists() else []


def markdown(inputs: Inputs, s: dict) -> str:
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    parts = [[("# Results: CBAM-ASPP-SqueezeNet grasp detection (Zhao et al. 2023, Sensors 23(13):5826) "
              "reproduced"), "",
              f"_Generated by `{inputs.command}` on {when}; regenerate it, do not edit it by hand._"
              + (" **Quick smoke run: the numbers are meaningless.**" if inputs.quick else "")],
             protocol(inputs, s), orderings(s["orderings"]), table1(s["table1"]),
             table2(s["table2"], inputs.budget["input_size"],
                    [r for r in s["speed"] if r["head"] == inputs.recipe["head"]]),
             real_crops(inputs.out), table3(s["table3"], s["scratch"]),
             figure12(s["table3"][-1], s["scratch"]), heads(s["head"], s["other_comparisons"]), cells(inputs)]
    return "\n\n".join("\n".join(p) for p in parts if p) + "\n"


def write(inputs: Inputs) -> list[pathlib.Path]:
    """results.md, results/summary.json, figures/fig12.png and figures/heads.png under inputs.out."""
    out = inputs.out
    s = summary(inputs)
    figures = [plot_figure12(inputs.results, out / "figures" / "fig12.png"),
               plot_heads(inputs.results, out / "figures" / "heads.png")]
    summary_path = out / "results" / "summary.json"
    summary_path.parent.mkdir(parents=True, exist_ok=True)
    summary_path.write_text(json.dumps({"budget": inputs.budget, "quick": inputs.quick,
                                        "environment": inputs.environment, **s}, indent=1, default=float) + "\n")
    md = out / "results.md"
    md.write_text(markdown(inputs, s))
    return [md, summary_path, *figures]
