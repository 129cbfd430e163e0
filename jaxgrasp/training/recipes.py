"""Named recipes: the defaults that work for one kind of data, selected with `--recipe NAME`.

A recipe only replaces defaults: every flag given on the command line still wins. The figures behind each
choice are in docs/real-crops.md.
"""

from __future__ import annotations

import argparse

RECIPES: dict[str, dict] = {
    # Real RGB photographs in the crop format of Chu et al. 2018 (224 px crops of Cornell; the by-source split
    # is the crop set's default). 10 epochs of 236 batches of 8 = 18,880 samples. The crops are already
    # rotated and shifted copies; more rotation, zoom or colour jitter did not help on the by-source
    # validation split at this budget (docs/results.md), so the augmentation is the default one.
    "cornell-crops": dict(
        dataset="cornell-crops", dataset_path="../shared/data/real/cornell-crops-train", use_depth=False,
        use_rgb=True, crop_size=224, input_size=128, batch_size=8, epochs=10, batches_per_epoch=236,
        val_batches=59, ckpt_name="cornell-crops.ckpt",
    ),
}


# What a data set's own format fixes, used when --dataset names it and neither a recipe nor a flag says
# otherwise: the crop set's frames are 224 px RGB crops, so the 300 px default crop cannot be cut from them.
DATASET_DEFAULTS: dict[str, dict] = {
    "cornell-crops": dict(crop_size=224),
}


def parse_with_recipe(parser: argparse.ArgumentParser, argv=None) -> argparse.Namespace:
    """Parse `argv`; with `--recipe NAME`, that recipe's values replace the parser's defaults first, and
    without one, `--dataset NAME`'s own (DATASET_DEFAULTS)."""
    known, _ = parser.parse_known_args(argv)
    name = getattr(known, "recipe", None)
    if name is not None:
        if name not in RECIPES:
            parser.error(f"--recipe {name}: unknown recipe; known: {', '.join(sorted(RECIPES))}")
        parser.set_defaults(**RECIPES[name])
    else:
        parser.set_defaults(**DATASET_DEFAULTS.get(getattr(known, "dataset", None), {}))
    return parser.parse_args(argv)
