"""Detect grasps in one camera frame and write them as JSON and as a PNG drawn over the image.

    python -m train.predict                                  # checkpoints/cornell.ckpt on a synthetic scene
    python -m train.predict --ckpt DIR --depth pcd0100d.tiff [--rgb pcd0100r.png] --out DIR
    python -m train.predict --export checkpoints/cornell.safetensors --depth frame.png --depth-scale 0.001
    python -m train.predict --pretrained cbam-aspp-squeezenet-cornell-rgb --rgb pcd0100r.png   # shipped model

The frame is cropped and normalised as in training (the checkpoint's input spec) and the grasps are given in
full-frame pixels. Depth files: .tiff (float metres), .txt/.pcd (Cornell point cloud), .npy, 16-bit .png
(with --depth-scale). Without --depth/--rgb a synthetic 640x480 scene is generated (true grasps in green).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

from jaxgrasp.commands import prog_name
from jaxgrasp.commands.model_args import ModelChoice, add_model_arguments, build_detector, model_choice
from jaxgrasp.pretrained import output_stem, reference


@dataclasses.dataclass(frozen=True)
class PredictConfig:
    model: ModelChoice = ModelChoice()
    depth: str | None = None
    rgb: str | None = None
    out: str | None = None
    max_grasps: int = 5
    depth_scale: float | None = None
    synthetic_seed: int = 0


def parse_args(argv=None) -> PredictConfig:
    d = PredictConfig()
    p = argparse.ArgumentParser(prog=prog_name("predict"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_model_arguments(p)
    p.add_argument("--depth", default=d.depth, help="depth image of the frame")
    p.add_argument("--rgb", default=d.rgb, help="RGB image of the frame (also the PNG's background)")
    p.add_argument("--out", default=d.out, help="output folder (default: <ckpt or export without suffix>.predict)")
    p.add_argument("--max-grasps", type=int, default=d.max_grasps, help="grasps to return (default: %(default)s)")
    p.add_argument("--depth-scale", type=float, default=d.depth_scale,
                   help="metres per depth unit, e.g. 0.001 for millimetres (default: depth is in metres)")
    p.add_argument("--synthetic-seed", type=int, default=d.synthetic_seed,
                   help="seed of the synthetic scene used without --depth/--rgb (default: %(default)s)")
    a = p.parse_args(argv)
    return PredictConfig(model=model_choice(a), **{f.name: getattr(a, f.name) for f in dataclasses.fields(PredictConfig)
                                                   if f.name != "model"})


def main(argv=None) -> int:
    cfg = parse_args(argv)
    kind, value = cfg.model.source
    # Outputs go next to the checkpoint or export, or into the working directory for a shipped model.
    model_path = output_stem(reference(value) if kind == "pretrained" else value)
    from jaxgrasp.data.images import read_rgb
    from jaxgrasp.detect import predict_frame
    from jaxgrasp.frames import read_depth_file

    out = pathlib.Path(cfg.out) if cfg.out else model_path.absolute().parent / (model_path.name.split(".")[0]
                                                                                + ".predict")
    try:
        detector = build_detector(cfg.model)
        truth = None
        if cfg.depth is None and cfg.rgb is None:
            from jaxgrasp.data.synthetic import generate_sample

            scene = generate_sample(cfg.synthetic_seed, 0)
            depth, rgb, truth, name = scene.depth, scene.rgb, scene.rectangles, f"synthetic-{cfg.synthetic_seed}"
            inputs = {"synthetic": f"jaxgrasp.data.synthetic.generate_sample(seed={cfg.synthetic_seed}, index=0)"}
            print(f"no --depth/--rgb: generated synthetic scene {cfg.synthetic_seed} ({scene.families[0]}, "
                  f"{depth.shape[1]}x{depth.shape[0]}, {len(truth)} true grasps, drawn in green)")
        else:
            depth = read_depth_file(cfg.depth) if cfg.depth else None
            rgb = read_rgb(cfg.rgb) if cfg.rgb else None
            name = pathlib.Path(cfg.depth or cfg.rgb).stem
            inputs = {k: str(pathlib.Path(v).absolute()) for k, v in (("depth", cfg.depth), ("rgb", cfg.rgb)) if v}
        result = predict_frame(detector, out, name, depth=depth, rgb=rgb, max_grasps=cfg.max_grasps,
                               depth_scale=cfg.depth_scale, truth=truth, inputs=inputs)
    except (ValueError, OSError) as exc:  # FrameError, DataError, CheckpointError, ExportError are ValueErrors
        print(f"predict: error: {exc}", file=sys.stderr)
        return 2
    s = detector.spec
    print(f"ran {detector.source} on a {s.crop_size}-px centre crop resized to {s.input_size} px "
          f"({'+'.join(s.channels)})")
    for k, g in enumerate(result["grasps"]):
        print(f"  {k + 1}: centre ({g['x']:.1f}, {g['y']:.1f}) px, angle {g['angle_deg']:+.1f} deg, "
              f"opening {g['width']:.1f} px, quality {g['quality']:.3f}")
    if not result["grasps"]:
        print("  no grasp: no quality peak above the threshold")
    print(f"wrote {result['json']} and {result['png']}")
    return 0


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
