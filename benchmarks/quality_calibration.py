"""Calibrate a shipped model's top-grasp quality on real crops it never trained on, and show it.

    python -m benchmarks.quality_calibration                      # cbam-aspp-squeezenet-cornell-rgb, ../shared crops

The shipped RGB model trained on the train part of a by-source 0.8 split (seed 0) of the crop set; its 118
held-out source photographs are the only crops it has not seen. (docs/results/real/split.json is another
partition: about 80% of its val and test photographs are in the shipped model's training part, where its
quality is that of memorised photographs.) This script splits those 118 sources in two by photograph
(`--fit-fraction`, seeded): it fits the isotonic map (`jaxgrasp.calibration`) on the first part, for plain
decoding and for `--flip-average` decoding, and reads the second part once, before and after calibration.

Writes `<out>/<model>.json` (the per-crop qualities and outcomes, the partition, the maps, the reliability
tables and the ECE) and `<out>/<model>.reliability.png`, and prints the `calibration` entry that
jaxgrasp/pretrained/__init__.py stores for the model.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re

import numpy as np

DEFAULT_MODEL = "cbam-aspp-squeezenet-cornell-rgb"
DEFAULT_DATA = "../shared/data/real/cornell-crops-train"
DEFAULT_OUT = "docs/results/real/calibration"


def source_of(name: str) -> str:
    """The source photograph of a crop name (pcd0100r_preprocessed_3 -> pcd0100)."""
    match = re.match(r"(pcd\d+)", name)
    return match.group(1) if match else name


def partition_sources(names, fit_fraction: float, seed: int) -> dict[str, list[str]]:
    """{'fit': sources, 'test': sources}: the sources of `names`, shuffled with `seed`, cut at `fit_fraction`."""
    sources = sorted({source_of(n) for n in names})
    order = np.random.default_rng(seed).permutation(len(sources))
    cut = int(round(fit_fraction * len(sources)))
    return {"fit": sorted(sources[i] for i in order[:cut]), "test": sorted(sources[i] for i in order[cut:])}


def scored_crops(model: str, dataset_path: str, flip_average: bool) -> list[dict]:
    """Each held-out crop's top-1 quality and outcome (crops whose decoding found no grasp have quality None)."""
    from jaxgrasp.checkpoint import resolve
    from jaxgrasp.pretrained import reference
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint

    metrics = evaluate_checkpoint(resolve(reference(model)), step="latest", split="val", fraction=0.8,
                                  dataset="cornell-crops", dataset_path=dataset_path, flip_average=flip_average,
                                  progress=False, say=lambda *a: None)
    return [{"name": n, "quality": q, "right": bool(r)} for n, q, r in
            zip(metrics["per_image_name"], metrics["per_image_quality"], metrics["per_image_top1"])]


def calibrate(crops: list[dict], parts: dict[str, list[str]], label: str) -> dict:
    """Fit on the 'fit' sources' crops, score the 'test' sources' crops before and after."""
    from jaxgrasp.calibration import fit_isotonic, reliability

    def rows(part):
        keep = set(parts[part])
        chosen = [c for c in crops if source_of(c["name"]) in keep]
        found = [c for c in chosen if c["quality"] is not None]
        return (np.array([c["quality"] for c in found]), np.array([c["right"] for c in found]),
                len(chosen) - len(found))

    q_fit, y_fit, _ = rows("fit")
    q_test, y_test, no_grasp = rows("test")
    cal = fit_isotonic(q_fit, y_fit, fitted_on=label)
    return {"map": cal.to_dict(), "fit_images": int(q_fit.size), "fit_accuracy": float(y_fit.mean()),
            "test_images_without_grasp": no_grasp,
            "fit_before": reliability(q_fit, y_fit), "fit_after": reliability(cal(q_fit), y_fit),
            "test_before": reliability(q_test, y_test), "test_after": reliability(cal(q_test), y_test),
            "test_quality_quantiles": np.quantile(q_test, [0, 0.1, 0.5, 0.9, 1]).round(4).tolist()}


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.quality_calibration", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default=DEFAULT_MODEL, help="shipped model (default: %(default)s)")
    parser.add_argument("--dataset-path", default=DEFAULT_DATA, help="the crop set (default: %(default)s)")
    parser.add_argument("--fit-fraction", type=float, default=0.5,
                        help="share of the held-out sources the map is fitted on (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fit/test partition of the sources")
    parser.add_argument("--out", default=DEFAULT_OUT, help="output folder (default: %(default)s)")
    args = parser.parse_args(argv)
    from jaxgrasp.calibration import reliability_figure

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plain = scored_crops(args.model, args.dataset_path, flip_average=False)
    flipped = scored_crops(args.model, args.dataset_path, flip_average=True)
    parts = partition_sources([c["name"] for c in plain], args.fit_fraction, args.seed)
    where = (f"top-1 of {args.model} on the crops of {len(parts['fit'])} of the 118 source photographs held out "
             f"from its training (by-source 0.8 split, seed 0; fit/test partition seed {args.seed})")
    result = {"model": args.model, "dataset_path": str(pathlib.Path(args.dataset_path).absolute()),
              "command": "python -m benchmarks.quality_calibration " + " ".join(argv or []),
              "partition": parts, "plain": calibrate(plain, parts, where),
              "flip_average": calibrate(flipped, parts, where + ", decoded with --flip-average"),
              "crops": {"plain": plain, "flip_average": flipped}}
    png = reliability_figure(
        [("plain, raw quality", result["plain"]["test_before"]), ("plain, calibrated", result["plain"]["test_after"]),
         ("flip average, raw", result["flip_average"]["test_before"]),
         ("flip average, calibrated", result["flip_average"]["test_after"])],
        out / f"{args.model}.reliability.png",
        title=f"{args.model}: top-1 quality against the fraction right on the crops of {len(parts['test'])} "
              "held-out source photographs (read once); the map was fitted on another "
              f"{len(parts['fit'])}")
    path = out / f"{args.model}.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=1))
    tmp.replace(path)
    for kind in ("plain", "flip_average"):
        r = result[kind]
        print(f"{kind}: fitted on {r['fit_images']} crops; test {r['test_after']['images']} crops "
              f"(accuracy {r['test_before']['accuracy']:.3f}): ECE {r['test_before']['ece']:.3f} raw -> "
              f"{r['test_after']['ece']:.3f} calibrated; test qualities {r['test_quality_quantiles']}")
    print(f"figure: {png}\nresults: {path}")
    print("registry entry (jaxgrasp/pretrained/__init__.py, calibration=):")
    print(json.dumps({k: result[k]["map"] for k in ("plain", "flip_average")}))
    return result


if __name__ == "__main__":
    main()
