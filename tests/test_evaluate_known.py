"""Evaluation against known answers: the ground-truth maps of a batch, decoded and scored by `evaluate`, are
correct (top-1 100%); the same maps moved elsewhere are wrong (0%); padding rows count nowhere."""

import numpy as np
import pytest

from jaxgrasp.data import open_dataset
from jaxgrasp.data.config import PipelineConfig
from jaxgrasp.data.pipeline import make_loader
from jaxgrasp.data.synthetic import generate_dataset
from jaxgrasp.training.evaluate import evaluate

MAPS = ("quality", "cos", "sin", "width")


@pytest.fixture(scope="module")
def loader(tmp_path_factory):
    root = tmp_path_factory.mktemp("known")
    generate_dataset(root, 6, seed=3)
    # the crop centred on the labels, so that every true grasp lies inside the input (the decoder skips peaks
    # at the border: its known limit); 6 samples = a batch of 4 and one of 2 + 2 padding rows
    config = PipelineConfig(input_size=64, crop_size=200, crop="label-centre", batch_size=4, pad_remainder=True)
    return make_loader(open_dataset("cornell", root), None, config, train=False)


def _step(shift: bool = False):
    """An eval step that predicts the batch's own target maps (`shift`: moved by half the input, elsewhere)."""
    def eval_step(_variables, batch):
        maps = {k: np.asarray(batch[k], np.float32) for k in MAPS}
        if shift:
            maps = {k: np.roll(v, (32, 32), axis=(1, 2)) for k, v in maps.items()}
        valid = np.asarray(batch["valid"])
        # a loss that a padded row would change: 1 on valid rows, 100 on padding
        return maps, {"loss": np.where(valid, 1.0, 100.0)}
    return eval_step


def test_ground_truth_maps_score_100_percent_and_padding_counts_nowhere(loader):
    metrics, records = evaluate(_step(), None, loader, lambda b: b, top_k=1, min_distance=5)
    assert metrics["val_images"] == 6 and len(records) == 6  # the 2 padded rows of the last batch are not scored
    assert metrics["val_accuracy"] == 1.0
    assert metrics["val_loss"] == 1.0  # the padded rows' loss of 100 is not averaged in


def test_maps_of_the_wrong_place_score_0_percent(loader):
    metrics, _ = evaluate(_step(shift=True), None, loader, lambda b: b, top_k=1, min_distance=5)
    assert metrics["val_accuracy"] == 0.0 and metrics["val_top1_place_ok"] == 0.0


def test_flip_average_runs_each_batch_mirrored_too_and_averages_it_back(loader):
    """A network that sees the mirror image and answers with the mirrored maps (sin 2theta negated) scores as
    the plain one; each batch runs twice, the second time on the same images flipped along their width (and
    nothing else changed), and the losses are the first pass's."""
    seen = []

    def eval_step(_variables, batch):
        image = np.asarray(batch["image"])
        mirrored = len(seen) % 2 == 1
        if mirrored:
            first = seen[-1]
            assert np.array_equal(image, np.asarray(first["image"])[:, :, ::-1]), "2nd pass: not the mirror image"
            assert all(np.array_equal(batch[k], first[k]) for k in first if k != "image"), "2nd pass: other keys"
        else:
            assert not np.array_equal(image, image[:, :, ::-1])  # the check above can tell a mirror apart
        seen.append({k: np.array(v) for k, v in batch.items()})
        maps = {k: np.asarray(batch[k], np.float32) for k in MAPS}
        if mirrored:
            maps = {k: (-v if k == "sin" else v)[:, :, ::-1] for k, v in maps.items()}
        return maps, {"loss": np.where(np.asarray(batch["valid"]), 1.0 + mirrored, 100.0)}

    metrics, _ = evaluate(eval_step, None, loader, lambda b: b, top_k=1, min_distance=5, flip_average=True)
    assert len(seen) == 4  # two batches, each also mirrored
    assert metrics["val_accuracy"] == 1.0 and metrics["val_loss"] == 1.0
