"""A calibrated top-grasp quality: the isotonic map recovers a known calibration curve, the detector applies a
stored map (qualities become probabilities, the threshold a floor on them), and the shipped RGB model's map is
the one its calibration run measured."""

import importlib.util
import json
import pathlib

import numpy as np
import pytest

from jaxgrasp.calibration import CalibrationError, QualityCalibration, fit_isotonic, reliability
from jaxgrasp.detect import GraspDetector
from jaxgrasp.frames import InputSpec

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_the_isotonic_map_recovers_a_known_curve_and_removes_the_calibration_error():
    """Grasps right with probability q**2 at reported quality q: raw ECE is E[q - q**2] = 1/6; the fitted map
    is q**2, and on fresh draws its ECE is near 0."""
    rng = np.random.default_rng(0)
    q = rng.uniform(0, 1, 20_000)
    right = rng.uniform(0, 1, q.size) < q ** 2
    cal = fit_isotonic(q, right)
    grid = np.linspace(0.05, 0.95, 19)
    error = np.abs(cal(grid) - grid ** 2)
    assert error.mean() < 0.02 and error.max() < 0.08  # a step function fitted on noisy outcomes
    fresh = rng.uniform(0, 1, 20_000)
    fresh_right = rng.uniform(0, 1, fresh.size) < fresh ** 2
    assert reliability(fresh, fresh_right)["ece"] == pytest.approx(1 / 6, abs=0.01)
    assert reliability(cal(fresh), fresh_right)["ece"] < 0.02
    assert np.all(np.diff(cal(np.linspace(0, 1, 101))) >= 0)  # monotone: the ranking of grasps is kept


def test_a_small_fit_its_inverse_and_the_ece_by_hand():
    cal = fit_isotonic([0.4, 0.1, 0.3, 0.2, 0.2], [1, 0, 0, 1, 1])  # tie at 0.2 pooled: 0.2 -> 1.0, then PAV
    # means by quality: 0.1 -> 0, 0.2 -> 1 (2 crops), 0.3 -> 0, 0.4 -> 1; PAV pools 0.2 and 0.3: 2/3
    assert cal.raw == (0.1, 0.2, 0.3, 0.4) and cal.prob == pytest.approx((0, 2 / 3, 2 / 3, 1))
    assert cal(0.15) == pytest.approx(1 / 3) and cal(0.0) == 0 and cal(0.9) == 1
    assert cal.raw_threshold(2 / 3) == pytest.approx(0.2) and cal.raw_threshold(0.5) == pytest.approx(0.175)
    assert cal.raw_threshold(0.0) == -np.inf and cal.raw_threshold(1.01) == np.inf
    assert QualityCalibration.from_dict(json.loads(json.dumps(cal.to_dict()))) == cal
    rel = reliability([0.05, 0.95, 0.92], [0, 1, 0])  # bins 0 and 9: |0.05 - 0| + 2 |0.935 - 0.5|, over 3
    assert rel["ece"] == pytest.approx((0.05 + 2 * 0.435) / 3) and rel["count"][0] == 1 and rel["count"][9] == 2
    with pytest.raises(CalibrationError, match="raw must increase"):
        QualityCalibration(raw=(0.5, 0.4), prob=(0.1, 0.2))
    with pytest.raises(CalibrationError, match="at least 2"):
        fit_isotonic([0.5], [1])


def _two_blobs(size=64):
    """Maps with two quality blobs: height 1 at input pixel (20, 20), height 0.6 at (44, 44)."""
    rows, cols = np.mgrid[:size, :size]
    blob = lambda r, c: np.exp(-((rows - r) ** 2 + (cols - c) ** 2) / (2 * 3.0 ** 2))  # noqa: E731
    quality = (blob(20, 20) + 0.6 * blob(44, 44)).astype(np.float32)

    def predict(x):
        full = lambda v: np.broadcast_to(np.asarray(v, np.float32), (1, size, size, 1))  # noqa: E731
        return {"quality": full(quality[..., None]), "cos": full(1.0), "sin": full(0.0), "width": full(0.2)}

    return predict


def test_the_detector_applies_the_stored_map_and_thresholds_the_probability():
    spec, depth = InputSpec(("depth",), 64, 200), np.full((480, 640), 0.7, np.float32)
    raw = GraspDetector(predict=_two_blobs(), spec=spec, source="two blobs", threshold=0.05).detect(depth=depth)
    assert len(raw) == 2 and raw[0].quality > raw[1].quality > 0.3
    halve = QualityCalibration(raw=(0.0, 1.0), prob=(0.0, 0.5))
    flat = QualityCalibration(raw=(0.0, 1.0), prob=(0.9, 0.9))
    calibrated = GraspDetector(predict=_two_blobs(), spec=spec, source="two blobs", threshold=0.1,
                               calibration={"plain": halve, "flip_average": flat})
    got = calibrated.detect(depth=depth)
    assert [(g.x, g.y) for g in got] == [(g.x, g.y) for g in raw]  # the same grasps, in the same order
    assert [g.quality for g in got] == pytest.approx([g.quality / 2 for g in raw])
    between = (raw[0].quality + raw[1].quality) / 4  # a probability floor between the two calibrated qualities
    kept = GraspDetector(predict=_two_blobs(), spec=spec, source="two blobs", threshold=between,
                         calibration={"plain": halve, "flip_average": flat}).detect(depth=depth)
    assert [(g.x, g.y) for g in kept] == [(raw[0].x, raw[0].y)]
    assert GraspDetector(predict=_two_blobs(), spec=spec, source="two blobs", threshold=0.6,
                         calibration={"plain": halve, "flip_average": flat}).detect(depth=depth) == []
    flipped = GraspDetector(predict=_two_blobs(), spec=spec, source="two blobs", threshold=0.5, flip_average=True,
                            calibration={"plain": halve, "flip_average": flat}).detect(depth=depth)
    assert flipped and all(g.quality == pytest.approx(0.9) for g in flipped)  # the flip-average decoder's map


def test_the_shipped_rgb_model_carries_the_map_its_calibration_run_measured():
    from jaxgrasp import pretrained
    from jaxgrasp.pretrained.calibration import MEASURED, quality_calibration

    name = "cbam-aspp-squeezenet-cornell-rgb"
    stored = quality_calibration(pretrained.reference(name))
    run = json.loads((ROOT / MEASURED[name]["results"]).read_text())
    for kind in ("plain", "flip_average"):
        fitted = QualityCalibration.from_dict(run[kind]["map"])
        assert stored[kind].raw == pytest.approx(fitted.raw, abs=1e-6)
        assert stored[kind].prob == pytest.approx(fitted.prob, abs=1e-6)
        assert MEASURED[name]["test_ece"][kind] == pytest.approx(
            {"raw": run[kind]["test_before"]["ece"], "calibrated": run[kind]["test_after"]["ece"]}, abs=1e-4)
        assert run[kind]["test_after"]["ece"] < run[kind]["test_before"]["ece"]
    assert quality_calibration("squeezenet-cornell-depth") is None  # no real validation set at hand
    # the ensemble: its val-fitted map read worse on test than its raw quality (docs/results/real/ensemble)
    assert quality_calibration("cbam-aspp-squeezenet-x3-cornell-rgb") is None
    ensemble = json.loads((ROOT / "docs/results/real/ensemble/result.json").read_text())["calibration"]["plain"]
    assert ensemble["test_after"]["ece"] > ensemble["test_before"]["ece"]


@pytest.mark.slow
def test_the_shipped_detector_reports_calibrated_qualities(tmp_path, monkeypatch):
    from jaxgrasp import pretrained
    from jaxgrasp.pretrained.calibration import quality_calibration

    monkeypatch.setenv("JAXGRASP_CACHE", str(tmp_path / "cache"))
    name = "cbam-aspp-squeezenet-cornell-rgb"
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    cv2 = pytest.importorskip("cv2")
    cv2.rectangle(rgb, (290, 200), (350, 280), (20, 20, 200), -1)
    detector = GraspDetector.pretrained(name, threshold=0.0)
    assert detector.calibration == quality_calibration(name)
    raw = GraspDetector.pretrained(name, threshold=-np.inf, calibration=None).detect(rgb=rgb, max_grasps=3)
    got = detector.detect(rgb=rgb, max_grasps=3)
    assert got and [(g.x, g.y) for g in got] == [(g.x, g.y) for g in raw]
    assert [g.quality for g in got] == pytest.approx([detector.calibration["plain"](g.quality) for g in raw])
    assert GraspDetector.pretrained(name, runtime="jax").calibration == quality_calibration(name)
    if importlib.util.find_spec("onnxruntime"):  # the robot PC's runtime, and the shipped export file itself
        assert GraspDetector.pretrained(name, runtime="onnxruntime").calibration == quality_calibration(name)
        assert GraspDetector.from_export(pretrained.verified_export(name)).calibration == quality_calibration(name)
