"""benchmarks.paper_real: the real-crop Table 2's split, its runs' configs, and its report from made-up
results (no training here; `python -m benchmarks.paper_real --quick` is the smoke run)."""

import json
import sys

import pytest
from conftest import REPO

sys.path.insert(0, str(REPO))
from benchmarks import paper_real  # noqa: E402 (after the sys.path line it needs)


def test_the_split_is_by_source_photograph_and_made_once(real_data, tmp_path):
    path = paper_real.ensure_split(tmp_path, str(real_data / "cornell-crops-train"), say=lambda *_: None)
    split = json.loads(path.read_text())
    parts = {k: set(v) for k, v in split["splits"].items()}
    assert sorted(parts) == ["test", "train", "val"]
    names = [n for part in parts.values() for n in part]
    assert len(names) == len(set(names)) == 2360  # every crop in exactly one part
    sources = {k: {n.split("_")[0] for n in v} for k, v in parts.items()}
    assert not (sources["train"] & sources["val"] or sources["train"] & sources["test"]
                or sources["val"] & sources["test"])
    total = sum(len(s) for s in sources.values())
    assert total == 590 and abs(len(sources["train"]) / total - 0.7) < 0.01
    mtime = path.stat().st_mtime_ns
    paper_real.ensure_split(tmp_path, "/nonexistent", say=lambda *_: None)  # kept: never remade
    assert path.stat().st_mtime_ns == mtime


def test_a_run_is_the_recipe_with_the_network_and_seed_changed(tmp_path):
    from train.pretrain import parse_config

    argv = paper_real.pretrain_argv("squeezenet", 1, tmp_path, tmp_path / "work", paper_real.DATA, quick=False)
    config, recipe = parse_config(argv), parse_config(["--recipe", "cornell-crops"])
    assert (config.network, config.seed, config.split_file) == ("squeezenet", 1,
                                                                 str(paper_real.split_path(tmp_path)))
    assert config.epochs * config.batches_per_epoch * config.batch_size == 18880
    same = ("dataset", "use_rgb", "use_depth", "crop_size", "input_size", "head", "head_features", "loss", "lr",
            "lr_schedule", "rotate", "zoom", "flip")
    assert {k: getattr(config, k) for k in same} == {k: getattr(recipe, k) for k in same}
    assert recipe.network != "squeezenet"  # the flag did change something


def _record(network, seed, top1, angle=0.95, place=0.9):
    test = {"val_accuracy": top1, "val_top5_accuracy": top1 + 0.05, "val_top1_angle_ok": angle,
            "val_top1_place_ok": place}
    return {"network": network, "seed": seed, "samples": 18880, "best_step": 10, "best_val_accuracy": top1 + 0.01,
            "seconds": 1800.0, "train_images_per_s": 1.0, "top_k": 5, "test": test,
            "curve": [{"epoch": 1, "epoch_seconds": 200.0}, {"epoch": 2, "epoch_seconds": 5000.0},  # paused
                      {"epoch": 3, "epoch_seconds": 180.0}, {"epoch": 4, "epoch_seconds": 190.0}]}


def test_report_from_made_up_results_says_which_orderings_hold(tmp_path):
    from benchmarks import paper_report

    results = {"squeezenet": [_record("squeezenet", 0, 0.70), _record("squeezenet", 1, 0.72)],
               "cbam-aspp-squeezenet": [_record("cbam-aspp-squeezenet", 0, 0.80),
                                        _record("cbam-aspp-squeezenet", 1, 0.84)]}
    split = {"splits": {"train": ["a"] * 7, "val": ["b"] * 2, "test": ["c"]}}
    env = {"cpu_model": "test CPU", "cores": 2}
    text = paper_real.section(results, split, env, quick=False)
    # images/s of the fastest epoch: 18,880 / 4 epochs / 180 s, not the paused run's wall rate
    assert ("| cbam-aspp-squeezenet | 0, 1 | 82.0 ± 2.8 | 87.0 ± 2.8 | 95.0 ± 0.0 | 90.0 ± 0.0 | 83.0 ± 2.8 | "
            "18,880 | 30.0 | 26.2 |") in text
    assert "Not run yet: cbam-squeezenet seed 0, cbam-squeezenet seed 1" in text
    (claim,) = paper_real.orderings(paper_real.rows(results))  # only the pair that both ran
    assert claim["held"] == "held" and claim["diff"] == pytest.approx(0.11)
    assert "**held**: CBAM-ASPP-SqueezeNet beats SqueezeNet on real crops" in text
    assert "Rescored" not in text
    before = _record("squeezenet", 1, 0.72)["test"]
    again = dict(_record("squeezenet", 1, 0.76), test_before=before, rescored="2026-12-18")
    text_again = paper_real.section(dict(results, squeezenet=[results["squeezenet"][0], again]), split, env, False)
    assert ("Rescored (`--rescore`, 2026-12-18): 1 run(s) scored again with today's decoder, same checkpoints, so "
            "their test split was read twice. Their mean test top-1 was 72.0% before, 76.0% now.") in text_again

    md = tmp_path / "results.md"
    md.write_text("# R\n\n## Table 2: single object\n\nrows\n\n## Table 3: multi\n\nmore\n")
    paper_real.place_section(md, text)
    doc = md.read_text()
    assert doc.index("## Table 2: single") < doc.index("## Table 2 on real") < doc.index("## Table 3")
    paper_real.place_section(md, text.replace("82.0", "99.9"))  # a later run replaces it, once
    doc = md.read_text()
    assert doc.count(paper_real.BEGIN) == 1 and "99.9" in doc and "82.0 ±" not in doc

    section_file = tmp_path / "results" / "real" / "section.md"
    section_file.parent.mkdir(parents=True)
    section_file.write_text(text)
    assert paper_report.real_crops(tmp_path)[0] == paper_real.BEGIN  # the regenerated report keeps it
