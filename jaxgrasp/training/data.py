"""From a run's configuration to its data: the (cached) data set folder, the reader and the split. Shared by
training and evaluation so both see the same samples; both batch them with `config.pipeline()`."""

from __future__ import annotations

import pathlib

from jaxgrasp.data import open_dataset
from jaxgrasp.data.splits import Split, make_split
from jaxgrasp.training.config import TrainConfig


def dataset_root(config: TrainConfig, *, say=print) -> pathlib.Path:
    """The data set folder; for `synthetic`, generated once into the cache (regenerated when stale)."""
    if config.dataset != "synthetic":
        return pathlib.Path(config.dataset_path)
    from jaxgrasp.data import synthetic

    mode = "multi" if config.synthetic_multi else "single"
    root = pathlib.Path(config.cache_dir).expanduser().absolute() / (
        f"synthetic-{mode}-n{config.synthetic_count}-s{config.synthetic_seed}")
    if synthetic.dataset_is_current(root, config.synthetic_count, config.synthetic_seed,
                                    multi=config.synthetic_multi):
        return root
    say(f"generating {config.synthetic_count} synthetic {mode}-object scenes into {root} (cached for later runs)")
    synthetic.generate_dataset(root, config.synthetic_count, config.synthetic_seed, multi=config.synthetic_multi,
                               workers=2, progress=config.progress)
    return root


def dataset_and_split(config: TrainConfig, *, say=print):
    root = dataset_root(config, say=say)
    fmt = "cornell" if config.dataset == "synthetic" else config.dataset
    reader = open_dataset(fmt, root, use_depth=config.use_depth, use_rgb=config.use_rgb)
    if config.split_file:
        split = Split.load(config.split_file)
    else:
        split = make_split(reader, kind=config.split_by, fractions=(config.split, 1.0 - config.split),
                           seed=config.seed, dataset=fmt, rotate=config.ds_rotate)
    return reader, split

