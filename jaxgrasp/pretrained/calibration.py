"""The shipped models' quality calibration: for each, the monotone map from its top grasp's quality to the
probability that the grasp is right by the rectangle metric (`jaxgrasp.calibration`), one for plain decoding
and one for --flip-average, with what it was fitted and measured on. `GraspDetector` applies it to a shipped
model, so that its `threshold` (and the commands' --threshold) is a floor on that probability.

Made by `python -m benchmarks.quality_calibration` (docs/results/real/calibration/, docs/real-crops.md): the
isotonic map fitted on the crops of 59 of the 118 source photographs the RGB model never trained on, its
expected calibration error read once on the crops of the other 59.

squeezenet-cornell-depth has none: its training (the authors') and validation photographs are not at hand,
and the two real depth frames here are too few to fit or check a map, so its quality stays raw (GG-CNN's
threshold 0.2 on the smoothed quality map).

cbam-aspp-squeezenet-x3-cornell-rgb (the ensemble) has none either: the map fitted on its val split made its test
ECE worse (plain decoding 0.082 raw, 0.112 mapped; its val crops were 80% right, its test crops 90%), so its
quality stays the raw grasp probability (python -m benchmarks.ensemble_real; docs/real-crops.md).
"""

from __future__ import annotations

from jaxgrasp.calibration import QualityCalibration

FITTED_ON = ("top-1 of cbam-aspp-squeezenet-cornell-rgb on the crops of 59 of the 118 source photographs held out "
             "from its training (by-source 0.8 split, seed 0; fit/test partition seed 0)")

CALIBRATIONS: dict[str, dict[str, QualityCalibration]] = {
    "cbam-aspp-squeezenet-cornell-rgb": {
        "plain": QualityCalibration(
            raw=(
                0.331766, 0.955875, 0.959606, 0.961327, 0.964109, 0.972835, 0.972843, 0.973401, 0.973558, 0.975175,
                0.975498, 0.978192, 0.978256, 0.990852, 0.99086, 0.995567, 0.995693, 0.998585,
            ),
            prob=(
                0.166667, 0.166667, 0.5, 0.5, 0.636364, 0.636364, 0.666667, 0.666667, 0.714286, 0.714286, 0.916667,
                0.916667, 0.930233, 0.930233, 0.943396, 0.943396, 1.0, 1.0,
            ),
            fitted_on=FITTED_ON),
        "flip_average": QualityCalibration(
            raw=(
                0.671048, 0.954285, 0.960026, 0.960746, 0.961301, 0.965971, 0.966034, 0.970096, 0.970171, 0.975053,
                0.975588, 0.992484, 0.992556, 0.994576,
            ),
            prob=(
                0.0, 0.0, 0.333333, 0.333333, 0.5, 0.5, 0.6, 0.6, 0.833333, 0.833333, 0.947674, 0.947674, 1.0, 1.0,
            ),
            fitted_on=FITTED_ON + ", decoded with --flip-average"),
    },
}

# Expected calibration error (10 bins) on the other 59 photographs' 234 crops with a grasp, read once.
MEASURED: dict[str, dict] = {
    "cbam-aspp-squeezenet-cornell-rgb": {
        "test_ece": {"plain": {"raw": 0.1345, "calibrated": 0.0799},
                     "flip_average": {"raw": 0.1321, "calibrated": 0.0866}},
        "test_crops": 234, "test_sources": 59, "fit_crops": 232, "fit_sources": 59,
        "results": "docs/results/real/calibration/cbam-aspp-squeezenet-cornell-rgb.json",
    },
}


def quality_calibration(name: str) -> dict[str, QualityCalibration] | None:
    """{'plain', 'flip_average'} maps of a shipped model (with or without the 'pretrained:' prefix); None for
    a model shipped uncalibrated."""
    return CALIBRATIONS.get(name.removeprefix("pretrained:"))
