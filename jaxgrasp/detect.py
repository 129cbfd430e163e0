"""GraspDetector: one camera frame in, grasps in full-frame pixels out, through JAX or through an export.

    detector = GraspDetector.from_checkpoint("checkpoints/cornell.ckpt")     # JAX
    detector = GraspDetector.from_export("checkpoints/cornell.safetensors")  # torch / torchscript / onnx, no JAX
    detector = GraspDetector.pretrained("cbam-aspp-squeezenet-cornell-rgb")  # shipped with the package (JAX)
    grasps = detector.detect(depth=depth_m, rgb=None, max_grasps=5)         # Grasp(x, y, angle, width, ...)

Detection is evaluation on one frame: the frame is checked, cropped and normalised as training did
(`jaxgrasp.frames`), the network's maps are decoded as evaluation decodes them (`jaxgrasp.decode`, GG-CNN's
smoothing and peak spacing), and the grasps are mapped back to the frame. The two backends differ only in
the function that turns an input batch into maps; this module imports neither JAX nor torch at import time,
and `from_export` never imports JAX.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Callable, Mapping

import numpy as np

from jaxgrasp.calibration import QualityCalibration
from jaxgrasp.decode import decode_distance, decode_maps
from jaxgrasp.decode import flip_average as average_with_mirror
from jaxgrasp.frames import InputSpec, PreparedFrame, prepare_frame, to_frame
from jaxgrasp.grasp import Grasp

Predict = Callable[[np.ndarray], Mapping[str, np.ndarray]]  # (B, S, S, C) float32 -> dict of (B, S, S, k) maps


@dataclasses.dataclass(frozen=True)
class Detection:
    """Everything one `detect` call computed: the grasps (full-frame pixels, best first), the prepared
    input and the raw maps of the one image (input pixels), for drawing and debugging."""

    grasps: list[Grasp]
    frame: PreparedFrame
    maps: dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class GraspDetector:
    """A network's forward (`predict`) with the input spec it was trained on and the decoding settings.

    `threshold` is the smoothed-quality floor of a peak (GG-CNN's 0.2); `min_distance` the peak spacing in
    input pixels (default: GG-CNN's 20 px at 300 px, scaled to input_size as evaluation does). `flip_average`:
    decode the average of the frame's maps and its mirror image's (`jaxgrasp.decode.flip_average`; two
    forward passes per frame).

    `calibration` ({'plain', 'flip_average'}: `jaxgrasp.calibration.QualityCalibration`; a shipped model's
    own, from the registry, unless given): then a grasp's quality is its calibrated probability of being
    right by the rectangle metric, and `threshold` is a floor on that probability (grasps below it are
    dropped; the default 0.2 drops those with less than a 20% chance, docs/real-crops.md).
    """

    predict: Predict
    spec: InputSpec
    source: str
    threshold: float = 0.2
    min_distance: int | None = None
    flip_average: bool = False
    calibration: Mapping[str, QualityCalibration] | None = None

    # -- construction ------------------------------------------------------------------------------------
    @classmethod
    def from_checkpoint(cls, directory: str | os.PathLike, *, step: int | str | None = None,
                        **settings) -> "GraspDetector":
        """The JAX model of a checkpoint (its best step, else its latest) with the input spec it was trained on,
        its BatchNorms folded into the convolutions (`jaxgrasp.models.fold`)."""
        from jaxgrasp import models
        from jaxgrasp.export import jax_forward, read_for_inference
        from jaxgrasp.models.fold import fold_batchnorm
        from jaxgrasp.pretrained import name_of
        from jaxgrasp.pretrained.calibration import quality_calibration

        if name_of(directory) is not None:
            settings.setdefault("calibration", quality_calibration(name_of(directory)))
        checkpoint, spec, _ = read_for_inference(directory, step)
        _, folded = fold_batchnorm(models.build_network(checkpoint.network), checkpoint.variables)
        forward = jax_forward(checkpoint.network, folded=True)

        def predict(x: np.ndarray) -> dict[str, np.ndarray]:
            return {k: np.asarray(v) for k, v in forward(folded, x).items()}

        return cls(predict=predict, spec=spec, source=f"{os.fspath(directory)} step {checkpoint.step} (JAX)",
                   **settings)

    @classmethod
    def pretrained(cls, name: str, *, runtime: str = "auto", **settings) -> "GraspDetector":
        """A model shipped with the package (`jaxgrasp.pretrained.names()`), offline, sha256 checked, on
        `runtime`: 'jax' (its weights), 'onnxruntime' (its shipped ONNX export: no JAX needed) or 'auto', the
        fastest one installed (`jaxgrasp.pretrained.pick_runtime`); `source` says which runs."""
        from jaxgrasp.pretrained import pick_runtime, reference, verified_export
        from jaxgrasp.pretrained.calibration import quality_calibration

        settings.setdefault("calibration", quality_calibration(name))  # on every runtime
        chosen = pick_runtime(name, runtime)
        if chosen == "jax":
            detector = cls.from_checkpoint(reference(name), **settings)  # BatchNorms folded
        else:
            detector = cls.from_export(verified_export(name, chosen), **settings)
        why = "the fastest runtime installed" if runtime == "auto" else "as asked"
        return dataclasses.replace(detector, source=f"{reference(name)} on {chosen} ({why})")

    @classmethod
    def from_export(cls, path: str | os.PathLike, **settings) -> "GraspDetector":
        """An export of `python -m train.export` (torch state_dict, TorchScript or ONNX) with the input spec
        its JSON sidecar records (and, for an export of a shipped model, that model's quality calibration).
        Imports torch (or onnxruntime), never JAX."""
        from jaxgrasp.export_runtime import load_export
        from jaxgrasp.pretrained import name_of
        from jaxgrasp.pretrained.calibration import quality_calibration

        exported = load_export(path)
        shipped = name_of(str(exported.sidecar.get("checkpoint", "")))
        if shipped is not None:
            settings.setdefault("calibration", quality_calibration(shipped))
        return cls(predict=exported.predict, spec=InputSpec.from_dict(exported.sidecar["input"]),
                   source=f"{os.fspath(path)} ({exported.format})", **settings)

    @property
    def peak_spacing(self) -> int:
        """The peak spacing decoding uses, in input pixels: `min_distance`, else evaluation's for this input spec
        (`jaxgrasp.decode.decode_distance`)."""
        if self.min_distance is not None:
            return int(self.min_distance)
        return decode_distance(self.spec.input_size, self.spec.crop_size)

    @property
    def quality_calibration(self) -> QualityCalibration | None:
        """The map this detector's decoding applies (plain or flip-averaged), None for raw qualities."""
        if not self.calibration:
            return None
        return self.calibration["flip_average" if self.flip_average else "plain"]

    # -- use ---------------------------------------------------------------------------------------------
    def detect(self, depth=None, rgb=None, *, max_grasps: int = 5, depth_scale: float | None = None) -> list[Grasp]:
        """Grasps of one full camera frame, best first: centre (x, y) and opening width in frame pixels,
        angle in radians (GG-CNN's convention), quality the smoothed quality map at the centre (the class head's:
        its grasp probability, `jaxgrasp.decode.grasp_maps`), mapped through `calibration` where there is one.

        `depth`: (H, W) float metres (NaN/0 holes are in-painted); integer or millimetre depth needs
        `depth_scale` (e.g. 0.001). `rgb`: (H, W, 3) uint8 in RGB order. Only the channels the network was
        trained on are used; a missing one is an error.
        """
        return self.detect_frame(depth, rgb, max_grasps=max_grasps, depth_scale=depth_scale).grasps

    def detect_frame(self, depth=None, rgb=None, *, max_grasps: int = 5,
                     depth_scale: float | None = None) -> Detection:
        """`detect` with the prepared input and the maps it decoded (see `Detection`)."""
        if int(max_grasps) < 1:
            raise ValueError(f"max_grasps must be at least 1, got {max_grasps}")
        frame = prepare_frame(self.spec, depth, rgb, depth_scale)
        maps = self.predict(frame.image[None])
        if self.flip_average:  # two calls, not a batch of two: an export may take batch 1 only
            maps = average_with_mirror(maps, self.predict(np.ascontiguousarray(frame.image[None, :, ::-1])))
        one = {k: np.asarray(v)[0] for k, v in maps.items()}
        calibration = self.quality_calibration
        floor = self.threshold if calibration is None else calibration.raw_threshold(self.threshold)
        in_input = [] if floor == np.inf else decode_maps(one, max_grasps=int(max_grasps),
                                                            min_distance=self.peak_spacing, threshold=floor)
        if calibration is not None:  # monotone: the same peaks in the same order, qualities as probabilities
            in_input = [g for g in (dataclasses.replace(g, quality=calibration(g.quality)) for g in in_input)
                        if g.quality >= self.threshold]
        grasps = sorted(to_frame(in_input, frame.matrix), key=lambda g: -g.quality)
        return Detection(grasps=grasps, frame=frame, maps=one)


def grasps_to_json(grasps: list[Grasp]) -> list[dict]:
    """JSON-able grasps (pixels, radians and degrees)."""
    return [{"x": g.x, "y": g.y, "angle": g.angle, "angle_deg": float(np.degrees(g.angle)), "width": g.width,
             "length": g.length, "quality": g.quality} for g in grasps]


# ---------------------------------------------------------------------------------------- output

TRUTH = (40, 220, 40)  # RGB: ground-truth rectangles (synthetic scenes)
CROP = (255, 220, 0)  # RGB: the square the network saw


def draw_detection(image: np.ndarray, detection: Detection, truth: np.ndarray | None = None) -> np.ndarray:
    """Copy of an (H, W, 3) uint8 RGB frame with the crop square, true rectangles (green, when given) and the
    predicted grasps drawn as `jaxgrasp.data.images.draw_rectangles` draws rectangles (opening edges red, jaws
    cyan; the best one thicker, each labelled with its rank)."""
    import cv2

    from jaxgrasp.data.images import draw_rectangles
    from jaxgrasp.data.transforms import warp_points
    from jaxgrasp.grasp import grasps_to_rectangles

    out = np.ascontiguousarray(image, dtype=np.uint8).copy()
    s = detection.frame.image.shape[0]
    corners = warp_points([[-0.5, -0.5], [s - 0.5, -0.5], [s - 0.5, s - 0.5], [-0.5, s - 0.5]],
                          np.linalg.inv(detection.frame.matrix))
    cv2.polylines(out, [np.round(corners).astype(np.int32)], True, CROP, 1, cv2.LINE_AA)
    if truth is not None:
        for rect in np.asarray(truth, dtype=np.float64).reshape(-1, 4, 2):
            cv2.polylines(out, [np.round(rect).astype(np.int32)], True, TRUTH, 1, cv2.LINE_AA)
    for rank, (g, rect) in reversed(list(enumerate(zip(detection.grasps, grasps_to_rectangles(detection.grasps))))):
        out = draw_rectangles(out, rect, thickness=2 if rank == 0 else 1)
        cv2.putText(out, f"{rank + 1}:{g.quality:.2f}", (int(g.x) + 4, int(g.y) - 4), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4, (255, 255, 0), 1, cv2.LINE_AA)
    return out


def predict_frame(detector: GraspDetector, out_dir: str | os.PathLike, name: str, *, depth=None, rgb=None,
                  max_grasps: int = 5, depth_scale: float | None = None, truth: np.ndarray | None = None,
                  inputs: Mapping[str, str] | None = None) -> dict:
    """Detect on one frame and write ``<name>.grasps.json`` and ``<name>.grasps.png`` (grasps over the RGB
    image, or over a grey view of the depth) into ``out_dir``; returns what the JSON holds plus the paths."""
    import json
    import pathlib

    from jaxgrasp.data.images import depth_to_rgb, write_rgb

    detection = detector.detect_frame(depth, rgb, max_grasps=max_grasps, depth_scale=depth_scale)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if rgb is not None:
        background = np.asarray(rgb)
    else:
        background = depth_to_rgb(detection.frame.depth if detection.frame.depth is not None else depth)
    png, js = out / f"{name}.grasps.png", out / f"{name}.grasps.json"
    write_rgb(png, draw_detection(background, detection, truth))
    record = {"source": detector.source, "inputs": dict(inputs or {}), "frame_shape": list(detection.frame.frame_shape),
              "input": detector.spec.to_dict(), "units": "pixels of the full frame (x = column, y = row); angle "
              "in radians, positive anti-clockwise on screen; width = gripper opening, length = jaw size",
              "grasps": grasps_to_json(detection.grasps)}
    js.write_text(json.dumps(record, indent=1))
    return dict(record, json=str(js), png=str(png))
