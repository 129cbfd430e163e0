"""Multi-object fine-tuning: `python -m train.finetune --init checkpoints/cornell.ckpt`.

With no other argument it fine-tunes the --init checkpoint's network on the default small multi-object set
(60 synthetic scenes of 3-6 objects, split 7:3 image-wise as in the paper, the split saved in the logs) with
the backbone frozen up to fire7 (preset 'early': stem, cbam1, fire2-fire7, BatchNorms included), its top
(fire8, fire9, cbam2) fine-tuned from the checkpoint and the head (conv10, ASPP, output convs)
re-initialised. The paper freezes the whole backbone (--freeze backbone); freezing less lets the backbone's
top adapt to scenes of several objects, which is why it is the default (the runs that chose it, with their
times and accuracies: benchmarks/README.md, "Fine-tuning: which layers to freeze"). It then writes:

  <outdir>/multi.ckpt                      orbax checkpoints (`checkpoints/` by default)
  <outdir>/multi.logs/metrics.jsonl        per epoch: losses, single-grasp and per-object accuracies
  <outdir>/multi.logs/curves.png           loss and accuracy curves
  <outdir>/multi.logs/predictions.png      predicted grasps on test scenes (the paper's Figure 11)
  <outdir>/multi.logs/split.json           the 7:3 split

and prints the metrics of the final checkpoint (see jaxgrasp.training.evaluate for their definitions).
With a 0.7 split there is no third part: the 'val' split is the paper's test split. The per-epoch figures
in metrics.jsonl are measured on it too, so choosing the best epoch by them would be choosing on the test
set; the command reports the last epoch instead (the checkpoints kept as "best" are still there).

--init takes a checkpoint directory from train.pretrain or train.import_torch (the authors' SqueezeNet), or
pretrained:NAME for a model shipped with the package (jaxgrasp.pretrained);
--init none trains from scratch (nothing frozen or re-initialised). The network and head are the --init
checkpoint's unless --network / --head are given; with another network, the leaves both nets share are loaded
and the rest (e.g. CBAM and ASPP when starting from the authors' SqueezeNet) is initialised afresh and
reported. --freeze, --reinit: presets backbone|early|head|none|all or regular expressions over parameter paths
(jaxgrasp.transfer);
--unfreeze-after N trains the frozen part too from epoch N + 1.
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from jaxgrasp.commands import prog_name
from jaxgrasp.pretrained import findable
from jaxgrasp.training import distributed
from jaxgrasp.training.config import TrainConfig, add_flags, from_args

if TYPE_CHECKING:  # reading one imports orbax: after flag parsing, so --help stays instant
    from jaxgrasp.checkpoint import Checkpoint

FINETUNE_DEFAULTS = dict(
    init="checkpoints/cornell.ckpt", dataset="synthetic", synthetic_multi=True, synthetic_count=60, split=0.7,
    ckpt_name="multi.ckpt", freeze=None, reinit=None, network=None, head=None, top_k=10,
)
TRANSFER = {"freeze": ("early",), "reinit": ("head",)}  # with --init; from scratch everything trains
NOTES = {"network": "the --init checkpoint's network (cbam-aspp-squeezenet with --init none)",
         "head": "the --init checkpoint's head (classification with --init none)",
         "freeze": "early (the backbone up to fire7) with --init, none with --init none (from scratch)",
         "reinit": "head with --init"}


def parse(argv=None) -> tuple[TrainConfig, Checkpoint | None]:
    """The run's TrainConfig and its --init checkpoint (read here once, for the network and head defaults,
    and handed to the loop so that it is not read again)."""
    parser = argparse.ArgumentParser(prog=prog_name("finetune"), description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flags(parser, defaults=FINETUNE_DEFAULTS, default_notes=NOTES)
    distributed.add_flags(parser)
    args = parser.parse_args(argv)
    distributed.initialize_from_args(args)  # several processes: jax.distributed, before any JAX computation
    if args.init is not None and not findable(args.init):
        parser.error(f"--init {args.init}: no such checkpoint directory (write one with python -m train.pretrain "
                     "or python -m train.import_torch, or pass --init none to train from scratch)")
    init = None
    if args.init is not None:
        from jaxgrasp.checkpoint import read_checkpoint

        init = read_checkpoint(args.init)
    if args.network is None:
        args.network = init.network["name"] if init else TrainConfig.network
    if args.head is None:
        args.head = init.network.get("options", {}).get("head", TrainConfig.head) if init else TrainConfig.head
    for key, preset in TRANSFER.items():
        if getattr(args, key) is None:
            setattr(args, key, preset if args.init is not None else ())
    return from_args(args), init


def parse_config(argv=None) -> TrainConfig:
    return parse(argv)[0]


def main(argv=None):
    config, init = parse(argv)
    from jaxgrasp.training.checkpoint_eval import evaluate_checkpoint, summary_line
    from jaxgrasp.training.loop import fit  # after flag parsing, so --help stays instant

    result = fit(config, init=init)
    figure = result.log_dir / "predictions.png"
    metrics = evaluate_checkpoint(result.ckpt_dir, step="latest", split="val", figure=figure, figure_samples=6,
                                  split_file=str(result.log_dir / "split.json"), progress=False)
    if not distributed.is_main():
        return result, metrics
    (result.log_dir / "final_metrics.json").write_text(json.dumps(metrics, indent=1))
    print(f"done in {result.seconds / 60:.1f} min, {result.train_images_per_s:.1f} training images/s")
    print(f"final checkpoint (step {int(result.state.step)}, epoch {config.epochs}) on the test split: "
          + summary_line(metrics, config.top_k))
    print(f"checkpoint: {result.ckpt_dir}\ncurves: {result.curves}\npredictions: {metrics['figure']}\n"
          f"metrics: {result.log_dir / 'metrics.jsonl'}, {result.log_dir / 'final_metrics.json'}")
    return result, metrics


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()  # before JAX starts: a host device per core, glibc malloc tuned (JAXGRASP_NO_TUNING=1: off)
    run_main(main)
