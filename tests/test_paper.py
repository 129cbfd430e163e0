"""benchmarks.paper: the budget, the run configs and their commands, resuming from saved results, the report
from made-up results (no training), and one `--quick` run of the whole report in a subprocess (slow)."""

import argparse
import dataclasses
import json
import os
import pathlib
import shlex
import subprocess
import sys

import jax
import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # benchmarks/ is not an installed package
from benchmarks import paper, paper_report  # noqa: E402 (after the sys.path line it needs)

PNG = b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------------------------ budget
def test_full_budget_fits_two_hours_and_bad_budgets_name_the_field():
    assert paper.FULL.validate().estimated_minutes() <= 120
    assert paper.QUICK.validate().seeds == (0,) and len(paper.FULL.seeds) >= 3
    with pytest.raises(ValueError, match="single_fractions"):
        dataclasses.replace(paper.FULL, single_fractions=(0.8, 0.2)).validate()
    with pytest.raises(ValueError, match="multi_fractions"):
        dataclasses.replace(paper.FULL, multi_fractions=(0.6, 0.3, 0.3)).validate()
    with pytest.raises(ValueError, match="seeds"):
        dataclasses.replace(paper.FULL, seeds=(1, 1)).validate()


def test_check_budget_refuses_to_mix_budgets(tmp_path):
    paths = paper.Paths(out=tmp_path, work=tmp_path / "work", cache_dir=str(tmp_path / "cache"))
    paper.check_budget(paper.QUICK, True, paths, force=False)
    paper.check_budget(paper.QUICK, True, paths, force=False)  # the same budget again: fine
    other = dataclasses.replace(paper.QUICK, epochs=3)
    with pytest.raises(SystemExit, match="epochs"):
        paper.check_budget(other, True, paths, force=False)
    paper.check_budget(other, True, paths, force=True)
    stored = json.loads((tmp_path / "results" / "budget.json").read_text())
    assert stored["epochs"] == 3 and stored["recipe"]["head"] == paper.RECIPE_HEAD
    stored["recipe"]["lr"] = 1.0  # as if train.pretrain's default learning rate had changed since
    (tmp_path / "results" / "budget.json").write_text(json.dumps(stored))
    with pytest.raises(SystemExit, match="recipe.lr"):
        paper.check_budget(other, True, paths, force=False)
    del stored["recipe"]["lr"], stored["recipe"]["split_kind"]  # fields that the runs predate
    (tmp_path / "results" / "budget.json").write_text(json.dumps(stored))
    paper.check_budget(other, True, paths, force=False)  # at their defaults: the same recipe


# ------------------------------------------------------------------------------------- configs, commands
@pytest.fixture(scope="module")
def fake_paths(tmp_path_factory):
    """Paths whose single-object cbam-aspp checkpoint exists (random weights, as train.import_torch writes
    one), so that the transfer configs can be built."""
    from jaxgrasp import models
    from jaxgrasp.checkpoint import save_variables

    root = tmp_path_factory.mktemp("paper")
    paths = paper.Paths(out=root, work=root / "work", cache_dir=str(root / "cache"))
    model = models.build(paper.ASPP)
    save_variables(root / "work" / f"single-{paper.ASPP}" / "seed1.ckpt",
                   jax.device_get(models.random_variables(model, 0)), models.describe(model))
    return paths


def test_single_config_is_pretrain_defaults_scaled_by_the_budget(fake_paths):
    from jaxgrasp.training.config import TrainConfig, add_flags, from_args

    budget = paper.FULL
    config = paper.run_config(paper.CELL_BY_NAME["single-cbam-squeezenet"], 2, budget, fake_paths)
    defaults = TrainConfig()
    assert (config.epochs, config.batches_per_epoch, config.input_size, config.seed) == (10, 50, 128, 2)
    assert (config.lr, config.loss, config.rotate, config.batch_size) == (defaults.lr, defaults.loss,
                                                                          defaults.rotate, 4)
    assert config.network == "cbam-squeezenet" and config.init is None and config.synthetic_count == 300
    assert (config.head, config.grasp_weight) == (defaults.head, defaults.grasp_weight)  # the recipe's head
    other = paper.run_config(paper.CELL_BY_NAME[f"single-{paper.ASPP}-{paper.OTHER_HEAD}"], 0, budget, fake_paths)
    assert other.head == paper.OTHER_HEAD != defaults.head
    same = paper.run_config(paper.CELL_BY_NAME[f"single-{paper.ASPP}"], 0, budget, fake_paths)
    assert dataclasses.replace(other, head=defaults.head, outdir=same.outdir) == same  # nothing else differs
    assert pathlib.Path(config.split_file) == fake_paths.split_file("single")
    # The train.pretrain command printed for the run parses back to the same configuration.
    train_cmd = paper.train_commands(paper.CELL_BY_NAME["single-cbam-squeezenet"], config)[0]
    train_cmd = shlex.split(train_cmd)
    assert train_cmd[:3] == ["python", "-m", "train.pretrain"]
    parser = argparse.ArgumentParser()
    add_flags(parser)
    assert from_args(parser.parse_args(train_cmd[3:])) == config


def test_multi_configs_transfer_from_their_own_checkpoint_or_from_scratch(fake_paths):
    from jaxgrasp.transfer import expand_patterns
    from train.finetune import parse_config

    transfer = paper.run_config(paper.CELL_BY_NAME[f"multi-{paper.ASPP}"], 1, paper.FULL, fake_paths)
    assert transfer.init == str((fake_paths.work / f"single-{paper.ASPP}" / "seed1.ckpt").absolute())
    assert transfer.freeze == ("backbone",) and transfer.reinit == ("head",) and transfer.top_k == 10
    assert transfer.synthetic_multi and transfer.synthetic_count == 60 and transfer.epochs == 10
    assert pathlib.Path(transfer.split_file) == fake_paths.split_file("multi")
    scratch = paper.run_config(paper.CELL_BY_NAME[f"multi-{paper.ASPP}-scratch"], 1, paper.FULL, fake_paths)
    assert scratch.init is None and scratch.freeze == () and scratch.reinit == ()
    assert scratch.network == paper.ASPP and scratch.batches_per_epoch == transfer.batches_per_epoch
    for cell, config in ((f"multi-{paper.ASPP}", transfer), (f"multi-{paper.ASPP}-scratch", scratch)):
        cmd = paper.train_commands(paper.CELL_BY_NAME[cell], config)
        assert cmd[0].startswith("python -m train.finetune ")
        parsed = parse_config(shlex.split(cmd[0])[3:])
        # '--freeze none' parses to ('none',): the same (empty) selection as ()
        assert [expand_patterns(p.freeze) for p in (parsed, config)] == [expand_patterns(config.freeze)] * 2
        assert dataclasses.replace(parsed, freeze=config.freeze, reinit=config.reinit) == config
        assert "--split test" in cmd[1] and cmd[2].endswith("--crop label-centre")


def test_runs_with_results_are_reused_and_missing_ones_listed(tmp_path):
    paths = paper.Paths(out=tmp_path, work=tmp_path / "work", cache_dir=str(tmp_path / "cache"))
    cell = paper.CELL_BY_NAME[f"multi-{paper.ASPP}"]  # a transfer cell: reused without looking for its source
    run_dir = paths.run_dir(cell.name, 0)
    run_dir.mkdir(parents=True)
    (run_dir / "result.json").write_text(json.dumps({"cell": cell.name, "seed": 0, "marker": 42}))
    said = []
    record = paper.ensure_run(cell, 0, paper.QUICK, paths, force=False, say=said.append)
    assert record["marker"] == 42 and "done before" in said[0] and len(said) == 1
    results, missing = paper.load_results(dataclasses.replace(paper.QUICK, seeds=(0, 1)), paths)
    assert list(results) == [cell.name] and len(missing) == 2 * len(paper.CELLS) - 1
    assert f"{cell.name} seed 1" in missing and f"{cell.name} seed 0" not in missing


# ---------------------------------------------------------------------------------------- report maths
def test_stat_and_compare():
    s = paper_report.stat([0.5, 0.7])
    assert s["mean"] == pytest.approx(0.6) and s["std"] == pytest.approx(0.1414213, abs=1e-6) and s["n"] == 2
    assert paper_report.stat([0.4])["std"] == 0.0
    c = paper_report.compare("a beats b", paper_report.stat([0.80, 0.82, 0.84]), paper_report.stat([0.70, 0.71, 0.72]))
    assert c["held"] == "held" and c["diff"] == pytest.approx(0.11) and "beyond" in c["note"]
    c = paper_report.compare("a beats b", paper_report.stat([0.70, 0.80]), paper_report.stat([0.76, 0.77]))
    assert c["held"] == "did not hold" and "within" in c["note"]
    c = paper_report.compare("faster", paper_report.stat([3, 4, 5]), paper_report.stat([8, 9, 10]),
                             higher_is_better=False, unit="epochs")
    assert c["held"] == "held" and c["diff"] == pytest.approx(-5)


def _run(cell: paper.Cell, seed: int, accuracy: float, curve: list[float]) -> dict:
    """A made-up result record in train_and_test's shape."""
    top_k = 10 if cell.data == "multi" else 5
    test = {"val_accuracy": accuracy, f"val_top{top_k}_accuracy": min(1.0, accuracy + 0.1)}
    rows = [{"epoch": i + 1, "val_accuracy": v, "val_loss": 1 - v} for i, v in enumerate(curve)]
    if cell.data == "multi":
        test.update({"val_object_accuracy": accuracy, f"val_object_top{top_k}_accuracy": accuracy + 0.05,
                     "val_scene_accuracy": accuracy / 2})
        for row in rows:
            row["val_object_accuracy"] = row["val_accuracy"]
    return {"cell": cell.name, "seed": seed, "network": cell.network, "head": cell.head, "data": cell.data,
            "init": cell.init, "top_k": top_k, "best_step": 10, "best_val_accuracy": max(curve), "seconds": 60.0,
            "curve": rows, "test": test, "test_label_centre": dict(test, val_accuracy=accuracy + 0.1,
                                                                   val_object_accuracy=accuracy + 0.1)}


def fake_inputs(out: pathlib.Path) -> paper_report.Inputs:
    """Made-up results in which CBAM-ASPP beats SqueezeNet by 10 pp (single) and transfer converges in 2
    epochs against scratch's 5 and ends 20 pp higher."""
    accuracy = {"single-squeezenet": 0.60, "single-cbam-squeezenet": 0.65, f"single-{paper.ASPP}": 0.70,
                f"single-{paper.ASPP}-{paper.OTHER_HEAD}": 0.50, "multi-squeezenet": 0.40,
                "multi-cbam-squeezenet": 0.45,
                f"multi-{paper.ASPP}": 0.50, f"multi-{paper.ASPP}-scratch": 0.30}
    fast, slow = [0.3, 0.5, 0.5, 0.5, 0.5], [0.1, 0.2, 0.3, 0.4, 0.5]
    results = {c.name: [_run(c, s, accuracy[c.name] + 0.01 * s, slow if c.init == "none" and c.data == "multi"
                             else fast) for s in (0, 1, 2)] for c in paper.CELLS}
    split = {"counts": {"train": 7, "val": 1, "test": 2}, "fractions": {"train": 0.7, "val": 0.1, "test": 0.2},
             "seed": 0}
    speed = [{"cell": c.name, "network": c.network, "head": c.head, "median_ms": 5.0, "images_per_s": 200.0}
             for c in paper.CELLS if c.data == "single"]
    params = [{"network": n, "head": h, "unique": 1000, "per_call": 1100, "mb_float32": 0.004,
               "torchsummary_mb": 0.0042} for h in paper.HEADS for n in paper.NETWORKS]
    recipe = {"head": paper.RECIPE_HEAD, "loss": "mse", "grasp_weight": 40.0, "lr": 3e-3, "lr_schedule": "cosine",
              "warmup_steps": 50, "rotate": "90", "flip": True, "zoom": 1.0, "crop_size": 300, "optimiser": "Adam",
              "finetune_freeze": ["backbone"], "finetune_reinit": ["head"], "finetune_top_k": 10, "top_k": 5}
    return paper_report.Inputs(
        budget=dataclasses.asdict(paper.FULL), quick=False, results=results, params=params, speed=speed,
        environment={"device": "cpu:cpu", "cores": 2, "cpu_model": "test", "jax": jax.__version__},
        splits={"single": split, "multi": split}, recipe=recipe, rerun={c.name: f"rerun {c.name}" for c in paper.CELLS},
        command="python -m benchmarks.paper", estimated_minutes=99.0, out=out)


def test_report_from_made_up_results(tmp_path):
    written = paper_report.write(fake_inputs(tmp_path))
    assert [p.name for p in written] == ["results.md", "summary.json", "fig12.png", "heads.png"]
    assert all(p.read_bytes()[:8] == PNG for p in written[2:])
    summary = json.loads((tmp_path / "results" / "summary.json").read_text())
    by_claim = {c["claim"].split(" (")[0]: c for c in summary["orderings"]}
    aspp_vs_sq = by_claim["CBAM-ASPP-SqueezeNet beats SqueezeNet on single objects"]
    assert aspp_vs_sq["held"] == "held" and aspp_vs_sq["diff"] == pytest.approx(0.10)
    faster = by_claim["Transfer converges faster"]
    # fast curve reaches 95% of 0.5 at epoch 2, slow at epoch 5
    assert (faster["a"], faster["b"], faster["held"]) == (2.0, 5.0, "held")
    higher = by_claim["Transfer ends higher"]
    assert higher["diff"] == pytest.approx(0.20) and higher["held"] == "held"
    md = (tmp_path / "results.md").read_text()
    for heading in ("## Protocol", "## Which of the paper's orderings held", "## Table 1", "## Table 2",
                    "## Table 3", "## Figure 12", "## Angle as class vs regression", "## Cells and how to rerun"):
        assert heading in md
    assert "| cbam-aspp-squeezenet | 3 | 71.0 ± 1.0 | 81.0 ± 1.0 |" in md  # Table 2: mean ± std in %
    assert "6 of 6 held" in md and "epochs 10, batches_per_epoch 50" in md and "seeds 0,1,2" in md
    assert "0.7/0.15/0.15" in md and "rerun multi-cbam-aspp-squeezenet-scratch" in md
    assert f"{paper.RECIPE_HEAD} head, mse loss" in md  # the recipe, read from TrainConfig
    (heads,) = summary["other_comparisons"]  # angle as class vs regression: 70 % vs 50 % whichever is the recipe's
    expected = 0.20 if paper.RECIPE_HEAD == "classification" else -0.20
    assert heads["diff"] == pytest.approx(expected)


# --------------------------------------------------------------------------------------- the quick run
def _quick(out: pathlib.Path, cache: pathlib.Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAXGRASP_CACHE=str(cache))  # with the session's XLA cache (conftest)
    proc = subprocess.run([sys.executable, "-m", "benchmarks.paper", "--quick", "--out", str(out)],
                          check=False, cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc


# Trained for real by the quick run: the two stages of one network, the single-object cell and the multi-object
# transfer from its checkpoint (the only dependency between cells). Every other cell gets a made-up result on
# disk (`_run`), which the run reuses as it would an interrupted report's: their networks are still built,
# counted (Table 1) and timed (Table 2's speed) for real. The other head and from-scratch cells differ only in
# their configs (test_single_config_..., test_multi_configs_...), and tests/test_training.py and
# tests/test_finetune.py train those through the same `fit`. (Each more cell for real costs its own compiles.)
REAL_CELLS = (paper.CELL_BY_NAME[f"single-{paper.ASPP}"], paper.CELL_BY_NAME[f"multi-{paper.ASPP}"])


@pytest.mark.slow
def test_quick_report_end_to_end(tmp_path):
    out, cache = tmp_path / "report", tmp_path / "cache"
    assert REAL_CELLS[1].source == REAL_CELLS[0].name
    reused = [c for c in paper.CELLS if c not in REAL_CELLS]
    for cell in reused:
        run_dir = paper.Paths(out=out, work=out / "work", cache_dir=str(cache)).run_dir(cell.name, 0)
        run_dir.mkdir(parents=True)
        (run_dir / "result.json").write_text(json.dumps(_run(cell, 0, 0.5, [0.25, 0.5])))
    proc = _quick(out, cache)
    assert proc.stdout.count("training ...") == len(REAL_CELLS)
    assert proc.stdout.count("done before, reusing") == len(reused)
    assert proc.stdout.count("rerun alone: python -m benchmarks.paper") == len(paper.CELLS)
    assert (cache / "synthetic-single-n12-s0" / "metadata.json").exists()  # data made under the test's cache
    assert (cache / "synthetic-multi-n8-s0" / "metadata.json").exists()
    md = (out / "results.md").read_text()
    # Table 1 from jaxgrasp.models.params: unique and per-call (torchsummary) counts, conv10 at the recipe's 32
    # channels (the authors' 4 give 209,176 for squeezenet; 32 add 256*28 + 28 in conv10 and 4*28 in the heads).
    for row in ("| squeezenet | regression | 216,484 | 216,484 |",
                "| cbam-squeezenet | regression | 225,160 | 233,640 |",
                "| cbam-aspp-squeezenet | regression | 260,360 | 268,840 |",
                # the architecture as published (conv10 of 4): the paper's own counts
                "| squeezenet | regression, conv10 of 4 (as published) | 209,176 | 209,176 |",
                "| cbam-squeezenet | regression, conv10 of 4 (as published) | 217,852 | 226,332 |"):
        assert row in md
    assert "Quick smoke run" in md and "![Figure 12](figures/fig12.png)" in md
    assert (out / "figures" / "fig12.png").read_bytes()[:8] == PNG
    assert (out / "figures" / "heads.png").read_bytes()[:8] == PNG

    splits = {d: json.loads((out / "results" / "splits" / f"{d}.json").read_text()) for d in ("single", "multi")}
    assert splits["single"]["counts"] == {"train": 8, "val": 2, "test": 2}
    assert splits["multi"]["counts"] == {"train": 5, "val": 1, "test": 2}
    for split in splits.values():
        parts = [set(v) for v in split["splits"].values()]
        assert sum(map(len, parts)) == len(set().union(*parts))  # disjoint
    trained = {}
    for cell in REAL_CELLS:
        cell_dir = out / "results" / "runs" / cell.name
        assert json.loads((cell_dir / "split.json").read_text()) == splits[cell.data]
        config = json.loads((cell_dir / "seed0" / "config.json").read_text())
        result = trained[cell.name] = json.loads((cell_dir / "seed0" / "result.json").read_text())
        assert pathlib.Path(config["config"]["split_file"]).resolve() == \
            (out / "results" / "splits" / f"{cell.data}.json").resolve()
        assert config["config"]["epochs"] == 2 and config["config"]["input_size"] == 64
        assert any(c.startswith("python -m train.") for c in config["commands"])
        counts = splits[cell.data]["counts"]
        # validation scored the val scenes only; the test evaluation exactly the test scenes
        assert [row["val_images"] for row in result["curve"]] == [counts["val"]] * 2
        assert result["test"]["split"] == "test" and result["test"]["samples"] == counts["test"]
        assert result["test_label_centre"]["samples"] == counts["test"]
        assert result["best_step"] is not None
    summary = json.loads((out / "results" / "summary.json").read_text())
    assert len(summary["orderings"]) == 6 and all(c["held"] in ("held", "tie", "did not hold")
                                                   for c in summary["orderings"])
    assert all(r["images_per_s"] > 0 for r in summary["speed"])
    # the trained cells' test scores are the report's numbers
    ends = next(c for c in summary["orderings"] if c["claim"].startswith("Transfer ends higher"))
    scratch = json.loads((out / "results" / "runs" / f"multi-{paper.ASPP}-scratch" / "seed0" / "result.json")
                         .read_text())  # made up, reused
    scores = [trained[f"multi-{paper.ASPP}"]["test"]["val_object_accuracy"], scratch["test"]["val_object_accuracy"]]
    assert [ends["a"], ends["b"]] == pytest.approx(scores)
    assert sorted(r["cell"] for r in summary["speed"]) == sorted(c.name for c in paper.CELLS if c.data == "single")
