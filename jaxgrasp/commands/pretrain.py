"""Single-object pretraining: `python -m train.pretrain` (no arguments: synthetic data, about 10 minutes on 2 cores).

Writes `<outdir>/cornell.ckpt` (orbax checkpoints) and `<outdir>/cornell.logs` (metrics.jsonl, TensorBoard
events, curves.png, split.json). On real Cornell: `--dataset cornell --dataset-path PATH`; on the real RGB
crops of ../shared: `--recipe cornell-crops` (writes cornell-crops.ckpt).
"""

from __future__ import annotations

import argparse

from jaxgrasp.commands import prog_name
from jaxgrasp.training import distributed
from jaxgrasp.training.config import add_flags, from_args
from jaxgrasp.training.recipes import parse_with_recipe


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog_name("pretrain"), description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_flags(p)
    distributed.add_flags(p)
    return p


def parse_config(argv):
    """The TrainConfig these flags give (benchmarks build their runs from the command a user would type)."""
    return from_args(parse_with_recipe(parser(), argv))


def main(argv=None):
    args = parse_with_recipe(parser(), argv)
    config = from_args(args)
    distributed.initialize_from_args(args)  # several processes: jax.distributed, before any JAX computation
    from jaxgrasp.training.loop import fit  # after flag parsing, so --help stays instant

    result = fit(config)
    if not distributed.is_main():
        return result
    final = result.metrics.get("val_accuracy", float("nan"))
    print(f"done in {result.seconds / 60:.1f} min: final val accuracy {final:.3f}"
          f" (best {result.best_accuracy:.3f} at step {result.best_step}), "
          f"{result.train_images_per_s:.1f} training images/s")
    print(f"checkpoint: {result.ckpt_dir}\ncurves: {result.curves}\nmetrics: {result.log_dir / 'metrics.jsonl'}")
    return result


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)
    from jaxgrasp.runtime import configure_cpu

    configure_cpu()  # before JAX starts: a host device per core, glibc malloc tuned (JAXGRASP_NO_TUNING=1: off)
    run_main(main)
