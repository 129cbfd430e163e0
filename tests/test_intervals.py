"""The top-1 interval resamples whole groups of images (the crops of one photograph), not single images."""

import numpy as np
import pytest

from jaxgrasp.training.intervals import accuracy_interval, bootstrap_interval, record_groups


def test_groups_that_pass_or_fail_together_widen_the_interval_as_ten_trials_would():
    # 10 photographs of 5 crops each, 5 photographs wholly right and 5 wholly wrong: 50 crops but 10 trials.
    # The normal approximation: +-1.96 * sqrt(0.25 / 10) = 0.31 for the groups, sqrt(0.25 / 50) for the crops.
    correct = np.repeat([True] * 5 + [False] * 5, 5)
    by_photo = bootstrap_interval(correct, np.repeat(np.arange(10), 5))
    by_crop = bootstrap_interval(correct, np.arange(50))
    assert by_photo == pytest.approx((0.2, 0.8), abs=0.05)
    assert by_crop == pytest.approx((0.36, 0.64), abs=0.04)


def test_a_draw_scores_its_images_not_the_mean_of_its_groups():
    # A photograph of 9 right crops and one of 1 wrong crop: draws {A, A} 1.0, {A, B} 0.9 (half the draws),
    # {B, B} 0.0. The mean of the groups' fractions would put the middle at 0.5.
    correct, groups = [True] * 9 + [False], [0] * 9 + [1]
    assert bootstrap_interval(correct, groups, level=0.3) == pytest.approx((0.9, 0.9))


def test_no_spread_when_every_image_is_right_and_the_same_draws_for_a_seed():
    assert bootstrap_interval([True] * 8, [0, 0, 1, 1, 2, 2, 3, 3]) == (1.0, 1.0)
    outcomes, groups = [True, False, True, True, False, True], [0, 1, 1, 2, 3, 4]
    assert bootstrap_interval(outcomes, groups, seed=3) == bootstrap_interval(outcomes, groups, seed=3)


def test_outcomes_without_a_group_each_are_refused():
    with pytest.raises(ValueError, match="one group per outcome"):
        bootstrap_interval([True, False], [0])
    with pytest.raises(ValueError, match="one group per outcome"):
        bootstrap_interval([], [])


def _record(top1, ids=None):
    return {"top1": top1, **({"objects": {"ids": ids}} if ids is not None else {})}


def test_records_group_by_shared_object_ids_as_the_object_wise_split_does():
    records = [_record(True, [100]), _record(False, [100]), _record(True, [101, 102]), _record(True, [102]),
               _record(False)]
    groups, unit = record_groups(records)
    assert groups.tolist() == [0, 0, 1, 1, 2] and "object id" in unit
    result = accuracy_interval(records)
    assert result["val_interval_groups"] == 3 and result["val_interval_unit"] == unit
    low, high = result["val_accuracy_interval"]
    assert 0.0 <= low < 0.6 < high <= 1.0


def test_ids_that_join_every_image_or_no_ids_fall_back_to_single_images():
    per_scene = [_record(True, [0, 1]), _record(False, [0, 1]), _record(True, [0])]  # ids numbered per scene
    assert record_groups(per_scene)[0].tolist() == [0, 1, 2] and record_groups(per_scene)[1] == "images"
    assert record_groups([_record(True), _record(False)])[1] == "images"


def test_the_ensemble_report_prints_each_test_figure_with_its_interval():
    from benchmarks.ensemble_real import table

    def scores(accuracy, low, high):
        return {"accuracy": accuracy, "accuracy_interval": [low, high], "top5_accuracy": 0.9, "top1_angle_ok": 0.97,
                "top1_place_ok": 0.85}

    calibration = {"test_before": {"ece": 0.14}, "test_after": {"ece": 0.04}}
    result = {"members": [{"seed": 0, "best_epoch": 10, "val_top1": 0.875}],
              "test": {"seed0": scores(0.815, 0.756, 0.871), "ensemble_plain": scores(0.84, 0.784, 0.891),
                       "ensemble_flip_average": scores(0.837, 0.772, 0.896)},
              "val": {"plain": {"accuracy": 0.88}, "flip_average": {"accuracy": 0.889}},
              "calibration": {"plain": calibration, "flip_average": calibration}}
    lines = table(result).splitlines()
    assert "test 95% interval (by photograph)" in lines[0]
    assert lines[2] == "| member seed 0 (epoch 10) | plain | 87.5% | 81.5% | 75.6%-87.1% | 90.0% | 97.0% | 85.0% |"
    assert lines[3].startswith("| **ensemble of 1** | plain | 88.0% | **84.0%** | 78.4%-89.1% |")
