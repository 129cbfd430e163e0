"""Import a torch state_dict (by default the authors' published SqueezeNet) as a jaxgrasp checkpoint.

    python -m train.import_torch [--state-dict PATH] [--network squeezenet] [--out checkpoints/squeezenet_authors]

The result opens with ``jaxgrasp.checkpoint.read_checkpoint(out)`` (network and variables).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys

from jaxgrasp.commands import prog_name

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = pathlib.Path(os.environ.get("JAXGRASP_SHARED", REPO.parent / "shared"))
AUTHORS_WEIGHTS = SHARED / "weights" / "squeezenet_cornell_epoch_44_iou_0.81_statedict.pt"


@dataclasses.dataclass(frozen=True)
class ImportConfig:
    state_dict: str | None = os.fspath(AUTHORS_WEIGHTS) if AUTHORS_WEIGHTS.is_file() else None
    network: str = "squeezenet"
    in_channels: int = 1
    head: str = "regression"
    out: str = "checkpoints/squeezenet_authors"
    overwrite: bool = False
    check_size: int = 64
    input_size: int = 300  # the authors' (GG-CNN's) training input: a 300 px crop at 300 px
    crop_size: int = 300


def parse_args(argv: list[str] | None = None) -> ImportConfig:
    d = ImportConfig()
    p = argparse.ArgumentParser(prog=prog_name("import_torch"), description=__doc__.splitlines()[0])
    p.add_argument("--state-dict", default=d.state_dict,
                   help=f"torch state_dict file (default: the authors' weights at {AUTHORS_WEIGHTS} when present)")
    p.add_argument("--network", default=d.network, help="jaxgrasp network name (default %(default)s)")
    p.add_argument("--in-channels", type=int, default=d.in_channels, help="input channels (default %(default)s)")
    p.add_argument("--head", default=d.head, choices=("regression", "classification"))
    p.add_argument("--out", default=d.out, help="checkpoint directory to write (default %(default)s)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--input-size", type=int, default=d.input_size,
                   help="the input size the weights were trained at, recorded as the checkpoint's input spec "
                        "(default %(default)s: the authors' and GG-CNN's)")
    p.add_argument("--crop-size", type=int, default=d.crop_size,
                   help="the square cut from a camera frame before the resize (default %(default)s)")
    p.add_argument("--check-size", type=int, default=d.check_size,
                   help="side of the random input on which torch and jax outputs must agree (default %(default)s)")
    a = p.parse_args(argv)
    if a.state_dict is None:
        p.error(f"--state-dict is required: the authors' weights are not at {AUTHORS_WEIGHTS}")
    return ImportConfig(state_dict=a.state_dict, network=a.network, in_channels=a.in_channels, head=a.head,
                        out=a.out, overwrite=a.overwrite, check_size=a.check_size, input_size=a.input_size,
                        crop_size=a.crop_size)


def main(argv: list[str] | None = None) -> int:
    cfg = parse_args(argv)
    from jaxgrasp.frames import CHANNELS, InputSpec
    from jaxgrasp.models import build
    from jaxgrasp.torch.importer import import_state_dict

    try:
        channels = {1: ("depth",), 3: ("rgb",), 4: CHANNELS}.get(cfg.in_channels)
        if channels is None:
            raise ValueError(f"--in-channels {cfg.in_channels}: 1 (depth), 3 (RGB) or 4 (RGB-D)")
        spec = InputSpec(channels=channels, input_size=cfg.input_size, crop_size=cfg.crop_size)
        model = build(cfg.network, cfg.in_channels, head=cfg.head)
        report = import_state_dict(cfg.state_dict, model, cfg.out, overwrite=cfg.overwrite,
                                   check_size=cfg.check_size, input_spec=spec.to_dict())
    except (ValueError, OSError) as exc:  # ConversionError is a ValueError; missing files, existing --out
        print(f"import_torch: error: {exc}", file=sys.stderr)
        return 2
    print(f"read {report.tensors} tensors from {report.state_dict}")
    print(f"network {report.network['name']} {report.network['options']}: {report.params:,} parameters")
    print(f"torch vs jax on a random {report.check_size}x{report.check_size} input: max |diff| "
          f"{report.max_abs_diff:.2e}")
    print(f"wrote checkpoint {report.out} (open with jaxgrasp.checkpoint.read_checkpoint); input spec: "
          f"{'+'.join(spec.channels)}, a {spec.crop_size} px crop at {spec.input_size} px")
    return 0


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
