"""Validation: the jit forward, host decoding into grasps, and the rectangle metric per image.

Kept separate from the train step so that `train.evaluate`, the training loop and the benchmarks score
predictions one way.
"""

from __future__ import annotations

import time
from typing import Callable, Iterable

import jax
import numpy as np

from jaxgrasp.decode import decode_maps, smooth_maps
from jaxgrasp.grasp import grasp_correct


def decode_distance(input_size: int, crop_size: int | None) -> int:
    """GG-CNN's 20-px peak spacing at 300 px, scaled to the network input's pixels."""
    scale = input_size / (crop_size or input_size)
    return max(1, int(round(20 * scale)))


def score_batch(maps: dict, batch: dict, *, top_k: int = 5, min_distance: int = 20,
                keep_images: bool = False) -> list[dict]:
    """Per-image records: predicted grasps and whether the top-1 / any of the top-k is correct.

    Padding rows (`valid` False) and images without ground truth are left out: they cannot be scored.
    `keep_images` adds the input, the true rectangles and the smoothed maps, for figures.
    """
    records = []
    n_img = maps["quality"].shape[0]
    valid = batch.get("valid", np.ones(n_img, bool))
    for i in range(n_img):
        n_true = int(batch["num_rectangles"][i])
        if not valid[i] or n_true == 0:
            continue
        truths = np.asarray(batch["rectangles"][i][:n_true], np.float64)
        one = {k: v[i] for k, v in maps.items()}
        grasps = decode_maps(one, max_grasps=top_k, min_distance=min_distance)
        correct = [grasp_correct(g, truths) for g in grasps]
        record = _figure_row(one, batch["image"][i], truths) if keep_images else {}
        record.update({
            "index": int(batch["index"][i]) if "index" in batch else i,
            "grasps": grasps,
            "top1": bool(correct[:1] and correct[0]),
            "topk": any(correct),
            "num_truths": n_true,
        })
        records.append(record)
    return records


def _figure_row(maps: dict, image: np.ndarray, truths: np.ndarray) -> dict:
    if "angle_logits" in maps:
        from jaxgrasp.grasp import class_to_angle

        angle = class_to_angle(np.argmax(np.asarray(maps["angle_logits"])[..., 1:], axis=-1) + 1)
        q, _, width = smooth_maps(maps["quality"], np.ones_like(maps["quality"]), np.zeros_like(maps["quality"]),
                                  maps["width"])
    else:
        q, angle, width = smooth_maps(maps["quality"], maps["cos"], maps["sin"], maps["width"])
    return {"image": np.asarray(image), "truths": truths, "maps": {"quality": q, "angle": angle, "width": width}}


def evaluate(eval_step: Callable, variables: dict, batches: Iterable[dict], put: Callable, *,
             top_k: int = 5, min_distance: int = 20, max_batches: int | None = None,
             keep_images: int = 0) -> tuple[dict, list[dict]]:
    """Mean losses, top-1 / top-k accuracy and images/s over `batches` (at most `max_batches`).

    The records of about the first `keep_images` images also carry what `figures.prediction_figure` draws.
    """
    losses: dict[str, list[float]] = {}
    records: list[dict] = []
    images, seconds = 0, 0.0
    for b, batch in enumerate(batches):
        if max_batches is not None and b >= max_batches:
            break
        start = time.perf_counter()
        maps, batch_losses = eval_step(variables, put(batch))
        maps = jax.device_get(maps)
        seconds += time.perf_counter() - start
        images += maps["quality"].shape[0]
        for k, v in jax.device_get(batch_losses).items():
            losses.setdefault(k, []).append(float(v))
        records.extend(score_batch(maps, batch, top_k=top_k, min_distance=min_distance,
                                   keep_images=len(records) < keep_images))
    if not records:
        raise ValueError("evaluation scored no image: the validation split is empty or has no ground truth")
    metrics = {f"val_{k}": float(np.mean(v)) for k, v in losses.items()}
    metrics["val_accuracy"] = float(np.mean([r["top1"] for r in records]))
    metrics[f"val_top{top_k}_accuracy"] = float(np.mean([r["topk"] for r in records]))
    metrics["val_images"] = len(records)
    metrics["val_images_per_s"] = images / max(seconds, 1e-9)
    return metrics, records
