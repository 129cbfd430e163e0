"""The model's proposals on a frame: its top grasps, which the labeller draws for the user to accept or reject."""

from __future__ import annotations

import threading

from jaxgrasp.data.images import read_depth, read_rgb
from jaxgrasp.label.store import Frame

RGB_MODEL, DEPTH_MODEL = "cbam-aspp-squeezenet-cornell-rgb", "squeezenet-cornell-depth"


def default_model(frames) -> str:
    """The shipped model that fits the frames: the RGB one when they have colour, else the depth one."""
    return f"pretrained:{RGB_MODEL if any('colour' in f.images for f in frames) else DEPTH_MODEL}"


def model_choice(spec: str, threshold: float):
    """A `--model` value (pretrained:NAME, an export file, a checkpoint folder) as a ModelChoice."""
    import pathlib

    from jaxgrasp.commands.model_args import ModelChoice

    if spec.startswith("pretrained:"):
        return ModelChoice(pretrained=spec.removeprefix("pretrained:"), threshold=threshold)
    if pathlib.Path(spec).is_file():
        return ModelChoice(export=spec, threshold=threshold)
    return ModelChoice(ckpt=spec, threshold=threshold)


class Proposer:
    """Top-`count` grasps of a detector on a frame, computed once per frame (one at a time: a JAX or ONNX
    forward is not worth running twice on one frame, and two tabs may ask at once)."""

    def __init__(self, detector, count: int = 5):
        self.detector, self.count = detector, int(count)
        self.source = detector.source
        self._cache: dict[str, list] = {}
        self._lock = threading.Lock()

    def __call__(self, frame: Frame):
        """(grasps, note): the grasps in frame pixels, best first, or [] with the reason."""
        with self._lock:
            if frame.name not in self._cache:
                self._cache[frame.name] = self._propose(frame)
            return self._cache[frame.name]

    def _propose(self, frame: Frame):
        channels = self.detector.spec.channels
        missing = [c for c, view in (("rgb", "colour"), ("depth", "depth")) if c in channels and
                   view not in frame.images]
        if missing:
            return [], f"the model needs {' and '.join(missing)}, and this frame has none"
        rgb = read_rgb(frame.images["colour"]) if "rgb" in channels else None
        depth = read_depth(frame.images["depth"]) if "depth" in channels else None
        return self.detector.detect(depth=depth, rgb=rgb, max_grasps=self.count), ""
