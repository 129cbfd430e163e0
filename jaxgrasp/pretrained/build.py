"""Write the ONNX exports that ship beside the weights, and score a runtime on the real validation crops.

    python -m jaxgrasp.pretrained.build --out DIR [--int8 --dataset-path ../shared/data/real/cornell-crops-train]

Needs the training side (JAX, torch, onnx, onnxruntime); the robot side only reads what this writes
(`jaxgrasp.pretrained.verified_export`). The float32 export is `jaxgrasp.export.export_checkpoint` of the
shipped weights (its parity check included), its sidecar naming the model instead of a cache path. The int8
export is ONNX Runtime's own static quantisation (QDQ, per-channel int8 weights, uint8 activations, ranges
from the 99.999th percentile of `CALIBRATION_IMAGES` real training crops of the model's data set), with the
first convolution and the last six (the heads) kept in float: quantising every layer with min-max ranges
lost 3.8 points of top-1, this recipe 0.3. It ships only where it loses at most `INT8_BUDGET` of top-1 on the
validation crops (`score_runtime`; benchmarks/inference.py --runtimes prints the figure).
Prints the registry lines (`ShippedExport`) of what it wrote.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

import numpy as np

from jaxgrasp.pretrained import HERE, ShippedExport, get, names, reference, sha256_of

INT8_BUDGET = 0.005  # top-1 the int8 export may lose on the validation crops (half a point)
CALIBRATION_IMAGES = 256
FLOAT_CONVS = (1, 6)  # convolutions kept in float: the first one, the last six (the heads)


def _write_json(path: pathlib.Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def export_float(name: str, out_dir: str | os.PathLike) -> pathlib.Path:
    """NAME.onnx (+ sidecar) in out_dir from the shipped weights, parity-checked against the JAX model."""
    from jaxgrasp.export import export_checkpoint

    model = get(name)
    result = export_checkpoint(reference(model.name), "onnx", pathlib.Path(out_dir).absolute() / f"{model.name}.onnx")
    sidecar = json.loads(result.sidecar.read_text())
    sidecar.update(checkpoint=reference(model.name), step=0,
                   shipped={"weights": model.file, "weights_sha256": model.sha256, "runtime": "onnxruntime"})
    _write_json(result.sidecar, sidecar)
    return result.path


def crop_loader(name: str, split: str, dataset_path: str | os.PathLike, batch_size: int = 8):
    """The batches (prepared as evaluation prepares them) of the model's own data set and split: 'train' for
    calibration, 'val' for scoring (the by-source split the shipped model was trained and scored with)."""
    from jaxgrasp.checkpoint import read_checkpoint
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import make_loader
    from jaxgrasp.training.checkpoint_eval import config_from_checkpoint
    from jaxgrasp.training.data import dataset_and_split

    checkpoint = read_checkpoint(reference(name), variables=False)
    config = config_from_checkpoint(checkpoint.config, dataset_path=str(dataset_path), batch_size=batch_size)
    reader, data_split = dataset_and_split(config, say=lambda *a, **k: None)
    indices = data_split.indices(reader, split)
    return make_loader(reader, indices, PipelineConfig.from_train(config), train=False), config, len(indices)


def calibration_images(name: str, dataset_path, count: int = CALIBRATION_IMAGES) -> np.ndarray:
    """(count, S, S, C) float32 training inputs of the model's data set (never its validation crops)."""
    loader, _, _ = crop_loader(name, "train", dataset_path)
    images: list[np.ndarray] = []
    try:
        for batch in loader:
            keep = np.asarray(batch.get("valid", np.ones(len(batch["image"]), bool)), bool)
            images.extend(np.asarray(batch["image"], np.float32)[keep])
            if len(images) >= count:
                break
    finally:
        getattr(loader, "close", lambda: None)()
    return np.stack(images[:count])


def quantize_int8(float_path: str | os.PathLike, out: str | os.PathLike, images: np.ndarray) -> pathlib.Path:
    """ONNX Runtime's static int8 quantisation of a float export, calibrated on `images` (NHWC), with a
    sidecar that says how it was made."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from jaxgrasp.export_runtime import ONNX_INPUT, sidecar_path

    class Frames(CalibrationDataReader):
        def __init__(self):
            self.left = iter(np.ascontiguousarray(images.transpose(0, 3, 1, 2))[:, None])

        def get_next(self):
            x = next(self.left, None)
            return None if x is None else {ONNX_INPUT: x}

    float_path, out = pathlib.Path(float_path), pathlib.Path(out).absolute()
    prepared = out.with_name(f".{out.name}.{os.getpid()}.pre.onnx")
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.onnx")
    try:
        quant_pre_process(os.fspath(float_path), os.fspath(prepared))
        graph = onnx.load(os.fspath(prepared)).graph
        outputs = {o.name for o in graph.output}
        convs = [n.name for n in graph.node if n.op_type == "Conv"]
        keep = convs[:FLOAT_CONVS[0]] + convs[-FLOAT_CONVS[1]:] + [
            n.name for n in graph.node if any(o in outputs for o in n.output)]
        quantize_static(os.fspath(prepared), os.fspath(tmp), Frames(), quant_format=QuantFormat.QDQ,
                        per_channel=True, weight_type=QuantType.QInt8, activation_type=QuantType.QUInt8,
                        calibrate_method=CalibrationMethod.Percentile, nodes_to_exclude=keep)
        os.replace(tmp, out)
    finally:
        prepared.unlink(missing_ok=True)
        tmp.unlink(missing_ok=True)
    sidecar = json.loads(sidecar_path(float_path).read_text())
    sidecar.pop("parity", None)  # the float export's; the int8 one is judged by its accuracy
    sidecar["file"] = out.name
    sidecar["quantisation"] = {"by": "onnxruntime.quantization.quantize_static", "format": "QDQ",
                               "weights": "int8 per channel", "activations": "uint8",
                               "calibration": f"99.999th percentile of {len(images)} real training inputs of the "
                                              f"model's data set", "float_nodes": len(keep)}
    sidecar.setdefault("shipped", {})["runtime"] = "onnxruntime-int8"
    _write_json(sidecar_path(out), sidecar)
    return out


def score_runtime(name: str, predict, dataset_path, flip_average: bool = False) -> dict:
    """Top-1 (and top-k) of `predict` (NHWC batch -> maps, any runtime) on the model's validation crops,
    decoded and scored exactly as `train.evaluate` scores the JAX model."""
    from jaxgrasp.decode import decode_distance
    from jaxgrasp.training.evaluate import evaluate

    loader, config, count = crop_loader(name, "val", dataset_path)
    metrics, records = evaluate(lambda _, batch: (predict(np.asarray(batch["image"], np.float32)), {}), None, loader,
                                lambda b: b, top_k=config.top_k, flip_average=flip_average,
                                min_distance=decode_distance(config.input_size, config.crop_size),
                                iou_threshold=config.iou_threshold)
    return {"top1": metrics["val_accuracy"], f"top{config.top_k}": metrics[f"val_top{config.top_k}_accuracy"],
            "crops": metrics["val_images"], "split_samples": count,
            "per_crop_top1": [bool(r["top1"]) for r in records],
            "best": [(r["grasps"][0].x, r["grasps"][0].y, r["grasps"][0].angle) if r["grasps"] else None
                     for r in records]}


def registry_line(runtime: str, path: pathlib.Path, accuracy: dict | None = None) -> str:
    from jaxgrasp.export_runtime import sidecar_path

    entry = ShippedExport(runtime, path.name, sha256_of(path), sha256_of(sidecar_path(path)), accuracy or {})
    return repr(entry).replace("ShippedExport(", "ShippedExport(\n    ")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m jaxgrasp.pretrained.build", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=str(HERE), help="folder to write into (default: the package's, %(default)s)")
    p.add_argument("--model", action="append", choices=names(), help="only this model (default: all)")
    p.add_argument("--int8", action="store_true", help="also the int8 export of models with a validation set")
    p.add_argument("--dataset-path", default="../shared/data/real/cornell-crops-train",
                   help="the RGB model's crops: int8 calibration (train split) and scoring (val split)")
    a = p.parse_args(argv)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in a.model or names():
        path = export_float(name, out)
        print(f"{name}: wrote {path}\n{registry_line('onnxruntime', path)}")
        if a.int8 and get(name).training["dataset"] == "cornell-crops":
            q = quantize_int8(path, out / f"{name}.int8.onnx", calibration_images(name, a.dataset_path))
            print(f"{name}: wrote {q} (score it: benchmarks/inference.py --runtimes)\n"
                  + registry_line("onnxruntime-int8", q))
    return 0


if __name__ == "__main__":
    sys.exit(main())
