"""Validation: the jit forward, host decoding into grasps, and the rectangle metric per image and per object.

Kept separate from the train step so that `train.evaluate`, the training loop and the benchmarks score
predictions one way.

Each image's maps are decoded into at most k = `top_k` grasps: local maxima of the smoothed quality map at
least `min_distance` pixels apart, best first (`jaxgrasp.decode`). Image metrics, on every data set:

- `val_accuracy` (single-grasp top-1): the best grasp satisfies the rectangle metric against some true
  rectangle of the image (any object);
- `val_top{k}_accuracy`: one of the k grasps does.

Object metrics, on images whose rectangles carry object ids (batches' 'object_ids' (B, K), -1 padding; e.g.
`--synthetic-multi`), where the objects of an image are its distinct ids >= 0 among its listed rectangles:

- each decoded grasp is attributed to one object: the one owning the true rectangle whose centre is nearest
  to the grasp centre (ties: the lower id). An object's top-1 grasp is the best-ranked grasp attributed to
  it; an object with none attributed has no top-1 grasp (a failure);
- `val_object_accuracy` (top-1 per object): the fraction of objects whose top-1 grasp satisfies the
  rectangle metric against that object's rectangles;
- `val_object_top{k}_accuracy`: the fraction of objects for which one of the image's k grasps (attributed
  to it or not) satisfies the rectangle metric against that object's rectangles;
- `val_scene_accuracy` / `val_scene_top{k}_accuracy` (image level): the fraction of images in which every
  object is grasped in that sense (top-1 per object / top-k).

With k smaller than the number of objects, top-1 per object cannot reach 1: k also bounds how many objects
one image can have grasped.

Why top-1 grasps fail (`diagnose_grasp`), as two rates over the scored images: `val_top1_angle_ok`, the
best grasp's angle is within the metric's 30 degrees of some true rectangle's; `val_top1_place_ok`, its
centre, width and jaw would pass the IoU test against some true rectangle if it had that rectangle's angle.
A run limited by angle has the first low and the second high.
"""

from __future__ import annotations

import time
from typing import Callable, Iterable

import numpy as np

from jaxgrasp.decode import decode_maps, grasp_maps
from jaxgrasp.decode import flip_average as average_with_mirror
from jaxgrasp.grasp import Grasp, grasp_correct, rectangle_iou, rectangles_to_grasps, wrap_angle
from jaxgrasp.training.distributed import gather_batch, to_host

SCORED = ("num_rectangles", "rectangles", "object_ids", "index", "valid")  # the batch fields `score_batch` reads


def diagnose_grasp(grasp: Grasp, truths: np.ndarray, iou_threshold: float = 0.25,
                   angle_threshold: float = np.pi / 6) -> dict:
    """{'angle_ok', 'place_ok'} of one predicted grasp against an image's true rectangles (module docstring)."""
    true = rectangles_to_grasps(truths)
    angle_ok = any(abs(wrap_angle(t.angle - grasp.angle)) <= angle_threshold for t in true)
    place_ok = any(rectangle_iou(Grasp(grasp.x, grasp.y, t.angle, grasp.width, grasp.length).to_rectangle(),
                                 t.to_rectangle()) > iou_threshold for t in true)
    return {"angle_ok": bool(angle_ok), "place_ok": bool(place_ok)}


def score_batch(maps: dict, batch: dict, *, top_k: int = 5, min_distance: int = 20,
                keep_images: bool = False, iou_threshold: float = 0.25) -> list[dict]:
    """Per-image records: predicted grasps and whether the top-1 / any of the top-k is correct, plus
    'objects' (`score_objects`) where the image's rectangles carry object ids.

    Padding rows (`valid` False) and images without ground truth are left out: they cannot be scored.
    `keep_images` adds the input, the true rectangles and the smoothed maps, for figures. `iou_threshold`
    is the rectangle metric's (`grasp_correct`; GR-ConvNet's --iou-threshold).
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
        correct = [grasp_correct(g, truths, iou_threshold) for g in grasps]
        record = _figure_row(one, batch["image"][i], truths) if keep_images else {}
        if "object_ids" in batch:
            ids = np.asarray(batch["object_ids"][i][:n_true])
            if (ids >= 0).any():
                record["objects"] = score_objects(grasps, truths, ids, iou_threshold)
        record.update({
            "index": int(batch["index"][i]) if "index" in batch else i,
            "grasps": grasps,
            "top1": bool(correct[:1] and correct[0]),
            "topk": any(correct),
            "num_truths": n_true,
            **({f"top1_{k}": v for k, v in diagnose_grasp(grasps[0], truths, iou_threshold).items()} if grasps
               else {"top1_angle_ok": False, "top1_place_ok": False}),
        })
        records.append(record)
    return records


def score_objects(grasps: list, truths: np.ndarray, object_ids: np.ndarray, iou_threshold: float = 0.25) -> dict:
    """Per object of one image (ids >= 0, ascending): whether its top-1 grasp and whether any grasp is
    correct against its rectangles (module docstring); `assigned` is the object index of each grasp."""
    truths = np.asarray(truths, np.float64).reshape(-1, 4, 2)
    object_ids = np.asarray(object_ids).reshape(-1)
    labelled = object_ids >= 0
    ids = np.unique(object_ids[labelled])
    centres, owners = truths[labelled].mean(axis=1), object_ids[labelled]
    assigned = []
    for g in grasps:
        dist = np.hypot(centres[:, 0] - g.x, centres[:, 1] - g.y)
        nearest = np.flatnonzero(dist == dist.min())
        assigned.append(int(np.searchsorted(ids, owners[nearest].min())))
    top1, topk = [], []
    for o, oid in enumerate(ids):
        own = truths[object_ids == oid]
        mine = [g for g, a in zip(grasps, assigned) if a == o]
        top1.append(bool(mine) and grasp_correct(mine[0], own, iou_threshold))
        topk.append(any(grasp_correct(g, own, iou_threshold) for g in grasps))
    return {"ids": [int(v) for v in ids], "top1": top1, "topk": topk, "assigned": assigned}


def object_metrics(records: list[dict], top_k: int) -> dict:
    """The object- and scene-level metrics of the module docstring over the records that have objects
    (empty when none has)."""
    scored = [r["objects"] for r in records if "objects" in r]
    if not scored:
        return {}
    top1 = [v for s in scored for v in s["top1"]]
    topk = [v for s in scored for v in s["topk"]]
    return {
        "val_object_accuracy": float(np.mean(top1)),
        f"val_object_top{top_k}_accuracy": float(np.mean(topk)),
        "val_scene_accuracy": float(np.mean([all(s["top1"]) for s in scored])),
        f"val_scene_top{top_k}_accuracy": float(np.mean([all(s["topk"]) for s in scored])),
        "val_objects": len(top1),
    }


def _figure_row(maps: dict, image: np.ndarray, truths: np.ndarray) -> dict:
    q, angle, width = grasp_maps(maps)
    return {"image": np.asarray(image), "truths": truths, "maps": {"quality": q, "angle": angle, "width": width}}


def evaluate(eval_step: Callable, variables: dict, batches: Iterable[dict], put: Callable, *,
             top_k: int = 5, min_distance: int = 20, max_batches: int | None = None,
             keep_images: int = 0, iou_threshold: float = 0.25, flip_average: bool = False) -> tuple[dict, list[dict]]:
    """Mean losses, top-1 / top-k accuracy (and the object metrics where the data has object ids) and
    images/s over `batches` (at most `max_batches`). `flip_average`: grasps are decoded from the average of
    each image's maps and its mirror image's (`jaxgrasp.decode.flip_average`); the losses stay the first pass's.

    The records of about the first `keep_images` images also carry what `figures.prediction_figure` draws.
    Rows with `valid` False (the padding of a last partial batch, samples that failed to load) count in
    neither the losses nor the accuracies; `val_bad_samples` is how many samples failed.
    """
    sums: dict[str, float] = {}
    records: list[dict] = []
    images, scored_rows, seconds = 0, 0, 0.0
    iterator = iter(batches)
    try:
        for b, batch in enumerate(iterator):
            if max_batches is not None and b >= max_batches:
                break
            start = time.perf_counter()
            maps, batch_losses = eval_step(variables, put(batch))
            maps = to_host(maps)  # the whole batch's maps, also when it spans several processes
            if flip_average:
                mirrored = dict(batch, image=np.ascontiguousarray(np.asarray(batch["image"])[:, :, ::-1]))
                maps = average_with_mirror(maps, to_host(eval_step(variables, put(mirrored))[0]))
            seconds += time.perf_counter() - start
            images += maps["quality"].shape[0]
            batch = gather_batch({k: v for k, v in batch.items() if k in SCORED or (keep_images and k == "image")})
            valid = np.asarray(batch.get("valid", np.ones(maps["quality"].shape[0], bool)), bool)
            scored_rows += int(valid.sum())
            for k, v in to_host(batch_losses).items():  # per image: the valid rows only
                sums[k] = sums.get(k, 0.0) + float(np.sum(np.asarray(v, np.float64)[valid]))
            records.extend(score_batch(maps, batch, top_k=top_k, min_distance=min_distance,
                                       keep_images=len(records) < keep_images, iou_threshold=iou_threshold))
    finally:
        failed = dict(getattr(iterator, "failed", {}))
        getattr(iterator, "close", lambda: None)()
    if not records:
        raise ValueError("evaluation scored no image: the validation split is empty or has no ground truth")
    metrics = {f"val_{k}": v / max(scored_rows, 1) for k, v in sums.items()}
    metrics["val_bad_samples"] = len(failed)  # skipped (valid False), not replaced: each image counts once
    metrics["val_accuracy"] = float(np.mean([r["top1"] for r in records]))
    metrics[f"val_top{top_k}_accuracy"] = float(np.mean([r["topk"] for r in records]))
    for key in ("top1_angle_ok", "top1_place_ok"):
        metrics[f"val_{key}"] = float(np.mean([r[key] for r in records]))
    metrics.update(object_metrics(records, top_k))
    metrics["val_images"] = len(records)
    metrics["val_images_per_s"] = images / max(seconds, 1e-9)
    return metrics, records
