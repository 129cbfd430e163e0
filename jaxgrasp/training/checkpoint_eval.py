"""Evaluating a saved checkpoint: rebuild its network and data from what it recorded, score, draw.

`train.evaluate` is a thin wrapper around `evaluate_checkpoint`.
"""

from __future__ import annotations

import dataclasses
import pathlib

from jaxgrasp import models
from jaxgrasp.checkpoint import read_checkpoint
from jaxgrasp.data.config import PipelineConfig
from jaxgrasp.data.pipeline import make_loader
from jaxgrasp.decode import decode_distance
from jaxgrasp.figures import prediction_figure
from jaxgrasp.training import distributed
from jaxgrasp.training.config import TrainConfig
from jaxgrasp.training.data import dataset_and_split
from jaxgrasp.training.evaluate import evaluate
from jaxgrasp.training.intervals import accuracy_interval
from jaxgrasp.training.state import batch_sharded, make_mesh
from jaxgrasp.training.step import make_eval_step, put_batch, put_replicated


def config_from_checkpoint(stored: dict | None, **overrides) -> TrainConfig:
    """The run's TrainConfig (fields it did not record take today's defaults), with `overrides` applied."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {k: (tuple(v) if isinstance(v, list) else v) for k, v in (stored or {}).items() if k in known}
    values.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig(**values)


def evaluate_checkpoint(ckpt: str | pathlib.Path, *, step: str | int = "best", split: str = "val",
                        figure: str | pathlib.Path | None = None, figure_samples: int = 6,
                        fraction: float | None = None, jacquard_output: str | pathlib.Path | None = None,
                        flip_average: bool = False, say=print, **overrides) -> dict:
    """Top-1/top-k accuracy (with its 95% interval: `jaxgrasp.training.intervals`), losses and images/s of a
    checkpoint on a split of its data set.

    `overrides` are TrainConfig fields (e.g. dataset, dataset_path, split_file, batch_size, iou_threshold).
    With another data set than the run's, every sample is scored ('all'), unless a split is named for it:
    `split_file` (its `split` part is scored) or `fraction` (GG-CNN's --split, the training fraction: `split` of
    a split made with that fraction).
    Writes `figure` (PNG) and `jacquard_output` (`jaxgrasp.training.predictions`) when given. `flip_average`:
    see `jaxgrasp.training.evaluate.evaluate`.
    """
    checkpoint = read_checkpoint(ckpt, step)
    network, variables = checkpoint.network, checkpoint.variables
    new_data = any(overrides.get(k) is not None for k in ("dataset", "dataset_path"))
    config = config_from_checkpoint(checkpoint.config, **overrides, split=fraction)
    if network["options"].get("in_channels", config.in_channels) != config.in_channels:
        raise ValueError(f"{ckpt}: the network takes {network['options']['in_channels']} input channels, the "
                         f"data flags give {config.in_channels} (--use-depth/--use-rgb)")
    reader, data_split = dataset_and_split(config, say=say)
    every = split == "all" or (new_data and fraction is None and overrides.get("split_file") is None)
    indices = list(range(len(reader))) if every else data_split.indices(reader, split)
    model = models.build(network["name"], **network["options"])
    mesh = make_mesh(config.num_devices, batch_size=config.batch_size)
    shard_index, shard_count = distributed.process_shard(batch_sharded(mesh), config.batch_size)
    loader = make_loader(reader, indices, PipelineConfig.from_train(config, shard_index=shard_index,
                                                                    shard_count=shard_count), train=False)
    metrics, records = evaluate(make_eval_step(model, mesh, loss=config.loss_fn()), put_replicated(variables, mesh),
                                loader, lambda b: put_batch(b, mesh), top_k=config.top_k,
                                min_distance=decode_distance(config.input_size, config.crop_size),
                                keep_images=figure_samples if figure else 0, iou_threshold=config.iou_threshold,
                                flip_average=flip_average)
    metrics.update({"checkpoint": str(pathlib.Path(ckpt).absolute()), "network": network["name"],
                    "split": "all" if every else split, "samples": len(indices), "iou_threshold": config.iou_threshold,
                    "flip_average": flip_average})
    if figure and distributed.is_main():
        rows = [dict(r, caption=_caption(reader.names[r["index"]], r)) for r in records if "image" in r]
        rows = rows[:figure_samples]
        metrics["figure"] = str(prediction_figure(rows, figure, title=f"{network['name']} on {config.dataset}"))
    if jacquard_output and distributed.is_main():
        from jaxgrasp.training.predictions import write_jacquard_output

        metrics["jacquard_output"] = str(write_jacquard_output(jacquard_output, reader, records, config))
    metrics.update(accuracy_interval(records))
    metrics["per_image_top1"] = [bool(r["top1"]) for r in records]
    metrics["per_image_name"] = [reader.names[r["index"]] for r in records]
    # the best grasp's quality (None: no peak above the decoder's floor), what jaxgrasp.calibration fits
    metrics["per_image_quality"] = [float(r["grasps"][0].quality) if r["grasps"] else None for r in records]
    if any("objects" in r for r in records):
        metrics["per_image_objects_top1"] = [r["objects"]["top1"] if "objects" in r else None for r in records]
    return metrics


def _caption(name: str, record: dict) -> str:
    text = f"{name}: top-1 {'correct' if record['top1'] else 'wrong'}"
    if "objects" in record:
        objects = record["objects"]
        text += f", {sum(objects['top1'])}/{len(objects['top1'])} objects grasped (top-1 per object)"
    return text


def summary_line(metrics: dict, top_k: int) -> str:
    line = (f"{metrics['network']} on {metrics['val_images']} scored images of {metrics['samples']} "
            f"({metrics['split']} split): top-1 accuracy {metrics['val_accuracy']:.3f}, top-{top_k} "
            f"{metrics[f'val_top{top_k}_accuracy']:.3f}, loss {metrics['val_loss']:.4f}, "
            f"{metrics['val_images_per_s']:.1f} images/s (jit forward and transfer)")
    if "val_object_accuracy" in metrics:
        line += (f"\n{metrics['val_objects']} objects: top-1 per object {metrics['val_object_accuracy']:.3f}, "
                 f"top-{top_k} {metrics[f'val_object_top{top_k}_accuracy']:.3f}; every object of the image "
                 f"grasped {metrics['val_scene_accuracy']:.3f} (top-1 per object), "
                 f"{metrics[f'val_scene_top{top_k}_accuracy']:.3f} (top-{top_k})")
    if "val_accuracy_interval" in metrics:
        low, high = metrics["val_accuracy_interval"]
        line += (f"\ntop-1 95% interval {low:.3f}-{high:.3f}: where another draw of as many test images could "
                 f"put it (a bootstrap over {metrics['val_interval_groups']} {metrics['val_interval_unit']})")
    return line
