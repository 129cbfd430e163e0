"""Export a checkpoint for a robot without JAX, after checking it reproduces the JAX model.

    python -m train.export               # checkpoints/cornell.ckpt -> checkpoints/cornell.safetensors
    python -m train.export --ckpt DIR --format torch|torchscript|onnx [--out PATH]

torch: the torch mirror's state_dict (safetensors; .pt when --out ends in .pt); torchscript: a scripted
module for torch.jit.load; onnx: an ONNX model (checked with onnxruntime when installed). Each writes a JSON
sidecar <out>.json with the network config and the input spec of training (channels, input and crop size,
normalisation). The export must match the JAX model within --tolerance (max |diff| over all maps on a sample
input), else nothing is written. Prints the lines that load the export.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from jaxgrasp.commands import prog_name


@dataclasses.dataclass(frozen=True)
class ExportConfig:
    ckpt: str = "checkpoints/cornell.ckpt"
    format: str = "torch"
    out: str | None = None
    step: str | None = None
    tolerance: float = 1e-4


def parse_args(argv=None) -> ExportConfig:
    d = ExportConfig()
    p = argparse.ArgumentParser(prog=prog_name("export"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", default=d.ckpt,
                   help="checkpoint directory, or pretrained:NAME for a model shipped with the package (default: "
                        "%(default)s)")
    p.add_argument("--format", default=d.format, choices=("torch", "torchscript", "onnx"),
                   help="what to write (default: %(default)s)")
    p.add_argument("--out", default=d.out, help="file to write (default: next to the checkpoint, "
                                                "e.g. checkpoints/cornell.safetensors / .torchscript.pt / .onnx)")
    p.add_argument("--step", default=d.step, help="best (default: else the latest), latest or a step number")
    p.add_argument("--tolerance", type=float, default=d.tolerance, help="parity tolerance (default: %(default)g)")
    a = p.parse_args(argv)
    return ExportConfig(ckpt=a.ckpt, format=a.format, out=a.out, step=a.step, tolerance=a.tolerance)


def main(argv=None) -> int:
    cfg = parse_args(argv)
    from jaxgrasp.pretrained import findable

    if not findable(cfg.ckpt):
        print(f"export: error: {cfg.ckpt}: no such checkpoint directory. Train one with `python -m train.pretrain` "
              f"(writes checkpoints/cornell.ckpt), or import the authors' weights with `python -m "
              f"train.import_torch`, then pass --ckpt DIR", file=sys.stderr)
        return 2
    from jaxgrasp.checkpoint import CheckpointError
    from jaxgrasp.export import ParityError, export_checkpoint
    from jaxgrasp.export_runtime import ExportError
    from jaxgrasp.pretrained import PretrainedError

    try:
        r = export_checkpoint(cfg.ckpt, cfg.format, cfg.out, step=cfg.step, tolerance=cfg.tolerance)
    except ParityError as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 1
    except (ExportError, CheckpointError, PretrainedError, OSError) as exc:
        print(f"export: error: {exc}", file=sys.stderr)
        return 2
    s = r.input_spec
    print(f"exported {cfg.ckpt} step {r.step} ({r.network['name']}) as {r.format}: {r.path}")
    print(f"sidecar {r.sidecar}: input {'+'.join(s.channels)}, a {s.crop_size}-px square at the frame centre resized "
          f"to {s.input_size} px, {s.normalisation} normalisation (from {r.input_source})")
    print(f"parity: max |export - JAX| = {r.max_abs_diff:.2e} (tolerance {r.tolerance:g}; ran {r.checked})")
    print("load it without JAX:\n" + r.snippet)
    return 0


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
