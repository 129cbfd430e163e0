"""The cached data set: samples written in the Cornell layout, and the metadata that tells a cache is current.

On disk (`generate_dataset`): exactly the Cornell layout, sample i being `pcd{100 + i:04d}` in the folder
`{(100 + i) // 100:02d}` (so samples 0-99 are 01/pcd0100..pcd0199, as in the real set), written by
`jaxgrasp.data.cornell.write_cornell_sample` (RGB PNG, float32 LZW TIFF depth in metres, cpos.txt, cneg.txt,
and cpos_ids.txt in multi mode), plus `metadata.json` describing how the set was made.

Sample i depends only on (seed, i) through `np.random.default_rng([seed, i])`, so any subset regenerates
identically and the number of worker processes does not change the output.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time

import cv2
import numpy as np

from jaxgrasp.data.cornell import write_cornell_sample
from jaxgrasp.data.synthetic.config import SceneConfig
from jaxgrasp.data.synthetic.scenes import SyntheticScene, render_scene

GENERATOR_VERSION = 1
METADATA_FILE = "metadata.json"
FIRST_NUMBER = 100  # Cornell's first sample is pcd0100 in folder 01


def sample_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of sample `index` of the data set with `seed`: depends on nothing else."""
    if int(seed) != seed or seed < 0 or int(index) != index or index < 0:
        raise ValueError(f"seed and index must be non-negative integers, got seed={seed!r}, index={index!r}")
    return np.random.default_rng([int(seed), int(index)])


def generate_sample(seed: int, index: int, *, multi: bool = False, config: SceneConfig | None = None) -> SyntheticScene:
    """Sample `index` of the data set (seed, multi, config), exactly as generate_dataset writes it."""
    return render_scene(sample_rng(seed, index), multi=multi, config=config)


def sample_location(out_dir: str | os.PathLike, index: int) -> tuple[str, int]:
    """(folder, file number) of sample `index`: Cornell numbering, pcd0100 in 01 for index 0."""
    number = FIRST_NUMBER + int(index)
    return os.path.join(os.fspath(out_dir), f"{number // 100:02d}"), number


def dataset_metadata(count: int, seed: int, *, multi: bool, config: SceneConfig | None = None) -> dict:
    """What metadata.json holds for these arguments (compare with `dataset_is_current`)."""
    cfg = config or SceneConfig()
    return {
        "generator": "jaxgrasp.data.synthetic",
        "version": GENERATOR_VERSION,
        "seed": int(seed),
        "count": int(count),
        "mode": "multi" if multi else "single",
        "layout": "cornell: sample i is pcd{100+i:04d} in folder {(100+i)//100:02d}",
        "config": cfg.to_dict(),
    }


def dataset_is_current(out_dir: str | os.PathLike, count: int, seed: int, *, multi: bool = False,
                       config: SceneConfig | None = None) -> bool:
    """True when out_dir holds a complete data set made by this generator version with these arguments
    (metadata.json is written only after the last sample, so an interrupted run reads as stale)."""
    path = os.path.join(os.fspath(out_dir), METADATA_FILE)
    try:
        with open(path) as f:
            stored = json.load(f)
    except (OSError, ValueError):
        return False
    expected = dataset_metadata(count, seed, multi=multi, config=config)
    return all(stored.get(k) == v for k, v in expected.items())


def _write_one(job) -> tuple[int, int]:
    out_dir, seed, index, multi, config = job
    scene = generate_sample(seed, index, multi=multi, config=config)
    folder, number = sample_location(out_dir, index)
    write_cornell_sample(folder, number, rgb=scene.rgb, depth=scene.depth, rectangles=scene.rectangles,
                         negatives=scene.negatives, object_ids=scene.object_ids if multi else None)
    return len(scene.rectangles), len(scene.negatives)


def _init_worker() -> None:
    cv2.setNumThreads(1)  # one process per core already


def generate_dataset(out_dir: str | os.PathLike, count: int, seed: int, *, multi: bool = False,
                     config: SceneConfig | None = None, workers: int = 1, progress: bool = False) -> dict:
    """Write samples 0..count-1 of (seed, multi, config) to out_dir in the Cornell layout, then metadata.json.

    workers > 1 uses a spawn-context process pool (safe next to JAX); the files do not depend on it.
    Returns the metadata plus 'positives' and 'negatives' (rectangle totals) and 'seconds'.
    """
    if int(count) != count or count < 0:
        raise ValueError(f"count must be a non-negative integer, got {count!r}")
    if int(workers) != workers or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    sample_rng(seed, 0)  # validates the seed before any file is touched
    cfg = config or SceneConfig()
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    meta_path = os.path.join(out_dir, METADATA_FILE)
    if os.path.exists(meta_path):
        os.remove(meta_path)  # stale until the last sample is written
    jobs = [(out_dir, int(seed), i, bool(multi), cfg) for i in range(int(count))]
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="sample", desc=f"synthetic {'multi' if multi else 'single'}")
    counts = []
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            counts.append(_write_one(job))
            if bar is not None:
                bar.update()
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
            for result in pool.imap(_write_one, jobs, chunksize=4):
                counts.append(result)
                if bar is not None:
                    bar.update()
    if bar is not None:
        bar.close()
    meta = dataset_metadata(count, seed, multi=multi, config=cfg)
    with open(meta_path, "w") as f:
        json.dump(meta, f, indent=1)
    return {**meta, "positives": int(sum(p for p, _ in counts)), "negatives": int(sum(n for _, n in counts)),
            "seconds": time.perf_counter() - start}
