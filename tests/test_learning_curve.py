"""benchmarks.learning_curve on a tiny budget: nested subsets by source photograph, the three arms, one test
split, results reused on a second call, and the table and PNG written."""

import json

import numpy as np
import pytest

from benchmarks import learning_curve as lc


def _split(names, sources_per_part=(6, 2, 2)):
    parts, start = {}, 0
    sources = sorted({lc.source_of(n) for n in names})
    for part, count in zip(("train", "val", "test"), sources_per_part):
        chosen = set(sources[start:start + count])
        parts[part] = [n for n in names if lc.source_of(n) in chosen]
        start += count
    return {"format": "jaxgrasp-split", "version": 1, "kind": "object", "grouping": "object-ids", "seed": 0,
            "fractions": {"train": 0.6, "val": 0.2, "test": 0.2}, "dataset": "cornell-crops", "dataset_path": None,
            "counts": {p: len(v) for p, v in parts.items()}, "splits": parts}


def test_subsets_are_nested_by_source_and_differ_by_seed():
    names = [f"pcd{s:04d}r_preprocessed_{v}" for s in range(40) for v in (1, 3, 5, 7)]
    split = _split(names, (30, 5, 5))
    small, large = (lc.subset_split(split, k, seed=0) for k in (4, 16))
    assert small["subset"]["k"] == 4 and len(small["splits"]["train"]) == 16  # every crop of each photograph
    assert set(small["subset"]["sources"]) < set(large["subset"]["sources"])  # nested
    assert small["splits"]["test"] == split["splits"]["test"] and small["splits"]["val"] == split["splits"]["val"]
    assert lc.subset_split(split, 4, seed=1)["subset"]["sources"] != small["subset"]["sources"]
    assert lc.subset_split(split, "all", seed=0)["counts"]["train"] == 120


@pytest.mark.slow
def test_a_tiny_learning_curve_runs_every_arm_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    monkeypatch.chdir(tmp_path)
    root = tmp_path / "crops"
    (root / "Images").mkdir(parents=True)
    (root / "Annotations").mkdir()
    import cv2

    rng = np.random.default_rng(0)
    for s in range(10):
        for v in (1, 3):
            name = f"pcd{s:04d}r_preprocessed_{v}"
            cv2.imwrite(str(root / "Images" / f"{name}.png"), rng.integers(0, 255, (224, 224, 3), dtype=np.uint8))
            (root / "Annotations" / f"{name}.txt").write_text("10 90 100 130 120\n")
    names = sorted(p.stem for p in (root / "Annotations").glob("*.txt"))
    (tmp_path / "split.json").write_text(json.dumps(_split(names)))
    argv = ["--quick", "--ks", "2", "--seeds", "0", "--work", "work", "--out", "out", "--dataset-path", str(root),
            "--split-file", "split.json", "--arms", "synthetic-early"]  # the other arms: their flags below
    records = lc.main(argv)
    assert [r["arm"] for r in records] == ["synthetic-early"]
    assert all(r["sources"] == 2 and r["crops"] == 4 and r["test_images"] == 4 for r in records)
    folder = tmp_path / "out" / "samples-16"
    assert (folder / "learning-curve.png").stat().st_size > 5000
    table = (folder / "table.md").read_text()
    assert "| 2 (4) |" in table and table.count("not run") == 2  # scratch, synthetic-all
    config = json.loads((folder / "runs" / "synthetic-early" / "k2" / "seed0" / "config.json").read_text())
    assert config["config"]["freeze"] == ["early"] and config["config"]["init"].endswith("synthetic-rgb.ckpt")
    command, flags = lc.run_argv("scratch", 2, 0, tmp_path / "s.json", tmp_path / "work", tmp_path / "w", str(root),
                                 lc.Budget(1, 2), quick=True)
    assert command == "pretrain" and flags[:2] == ["--recipe", "cornell-crops"] and "--init" not in flags
    from jaxgrasp.commands.pretrain import parse_config

    scratch = parse_config(flags)
    assert scratch.init is None and not scratch.freeze
    assert scratch.epochs * scratch.batches_per_epoch * scratch.batch_size == records[0]["samples"] == 16  # one budget
    command, flags = lc.run_argv("synthetic-all", 2, 0, tmp_path / "s.json", tmp_path / "work", tmp_path / "w",
                                 str(root), lc.Budget(1, 2), quick=True)
    assert command == "finetune" and flags[flags.index("--freeze") + 1] == "none"
    assert flags[flags.index("--reinit") + 1] == "head"
    assert flags[flags.index("--init") + 1].endswith("synthetic-rgb.ckpt")
    stamp = {p: p.stat().st_mtime_ns for p in folder.glob("runs/*/k2/seed0/result.json")}
    assert lc.main(argv) == records  # finished runs are reused, not trained again
    assert {p: p.stat().st_mtime_ns for p in stamp} == stamp
