"""The grain input pipeline: reader -> per-sample transform -> fixed-shape batches, for training and evaluation.

This module owns `make_loader` and the handling of samples that fail to load. What the batches contain is
decided by `jaxgrasp.data.config.PipelineConfig`, the per-sample work (geometry, normalisation, target maps) by
`jaxgrasp.data.transforms`; readers are any random-access `__len__`/`__getitem__ -> GraspSample` object that
pickles (grain's workers are spawned processes, so the entry point needs an `if __name__ == "__main__":`
guard).

Determinism. The pipeline is a `grain.MapDataset` of positions into the split's `indices`: shuffled per
epoch with a seed, repeated, mapped by a `RandomMap` whose generator grain derives from (seed, record index),
and batched *before* the multiprocessing stage. Workers then take whole batches round-robin, so the batch
sequence is the same whatever `num_workers` is (0, 1, 2, ...) and depends only on the config's seed.
Resuming from `GraspBatchIterator.get_state()` continues with exactly the batches the uninterrupted run would
have produced (with the same `num_workers`; grain's worker state is per worker).

Bad samples. In evaluation (train=False) a sample whose loading or transform raises becomes a row with `valid`
False, which no metric counts, so that every sample is scored at most once. In training it is replaced, inside
the worker, by the next position of the split (position + 1, + 2, ... modulo its length) and its index and
error message travel with the record as fixed-size arrays. The main-process iterator removes those arrays from
the batch, logs one WARNING per bad sample (naming its path and the error) and keeps the set of bad samples;
when more than `max_bad_fraction` of the split has failed it raises `TooManyBadSamplesError` naming them.
Replacement keeps batches full and shapes fixed without a 'valid' mask that every consumer would have to
honour, and the count works the same with and without worker processes because it happens where the batches
arrive. `MAX_ATTEMPTS` consecutive failures inside one record also raise (from the worker) naming them all.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Iterator, Sequence

import grain
import numpy as np

from jaxgrasp.data.config import PipelineConfig
from jaxgrasp.data.sample import DataError
from jaxgrasp.data.transforms import empty_record, transform_sample
from jaxgrasp.errors import UserError

logger = logging.getLogger(__name__)

MAX_ATTEMPTS = 8  # consecutive positions tried for one record before giving up
LISTED = 20  # bad samples named in the too-many error; the rest are counted
MESSAGE_BYTES = 512  # room for one failure's message (UTF-8, truncated) in a record
_BOOKKEEPING = ("failed_index", "failed_message")


class TooManyBadSamplesError(UserError, RuntimeError):
    """More samples failed to load than the configuration tolerates; the message lists them."""


# ------------------------------------------------------------------------------ the per-record map


def _sample_label(reader, index: int, sample=None) -> str:
    """The best name for a sample in a log line: its label file's path when known."""
    paths = getattr(sample, "paths", None)
    if not paths and callable(getattr(reader, "paths", None)):
        try:
            paths = reader.paths(index)
        except Exception:  # a label, not a load: never fail here
            paths = None
    if paths:
        return str(paths.get("grasps") or next(iter(paths.values())))
    names = getattr(reader, "names", None)
    if names is not None and 0 <= index < len(names):
        return str(names[index])
    return f"index {index}"


def _encode(message: str) -> np.ndarray:
    raw = message.encode("utf-8", "replace")
    if len(raw) > MESSAGE_BYTES:
        raw = raw[: MESSAGE_BYTES - 3] + b"..."
    out = np.zeros(MESSAGE_BYTES, np.uint8)
    out[: len(raw)] = np.frombuffer(raw, np.uint8)
    return out


def _decode(row: np.ndarray) -> str:
    return bytes(np.asarray(row, np.uint8)).rstrip(b"\0").decode("utf-8", "replace")


class LoadRecord(grain.transforms.RandomMap):
    """Position in the split -> one batch row (loads, transforms, replaces a bad sample by the next)."""

    def __init__(self, reader, indices: np.ndarray, config: PipelineConfig, augment: bool, replace: bool = True):
        self.reader = reader
        self.indices = np.asarray(indices, dtype=np.int64)
        self.config = config
        self.augment = augment
        self.replace = replace  # False (evaluation): a bad sample becomes a row with valid False

    def random_map(self, position, rng: np.random.Generator) -> dict[str, np.ndarray]:
        position = int(position)
        failed_index = np.full(MAX_ATTEMPTS, -1, np.int32)
        failed_message = np.zeros((MAX_ATTEMPTS, MESSAGE_BYTES), np.uint8)
        if position < 0:  # padding row of a final partial batch
            return self._invalid(failed_index, failed_message)
        # One seed per record, then one generator per attempt: a replacement sample gets fresh, fixed draws.
        record_seed = int(rng.integers(2**63))
        messages = []
        for attempt in range(MAX_ATTEMPTS if self.replace else 1):
            index = int(self.indices[(position + attempt) % len(self.indices)])
            sample = None
            try:
                sample = self.reader[index]
                if not len(sample.rectangles):
                    raise DataError("no finite grasp rectangle (the label file is empty or all NaN): a sample "
                                    "without grasps")
                record = transform_sample(sample, self.config, np.random.default_rng([record_seed, attempt]),
                                          augment=self.augment)
            except Exception as e:  # any failure of one sample is that sample's, reported by the parent
                message = f"{_sample_label(self.reader, index, sample)}: {type(e).__name__}: {e}"
                failed_index[attempt] = index
                failed_message[attempt] = _encode(message)
                messages.append(f"sample {index}: {message}")
                continue
            record.update(index=np.int32(index), valid=np.bool_(True), failed_index=failed_index,
                          failed_message=failed_message)
            return record
        if not self.replace:  # evaluation scores each sample once: skipped, counted, never replaced
            return self._invalid(failed_index, failed_message)
        raise TooManyBadSamplesError(f"{MAX_ATTEMPTS} consecutive samples of the split failed to load:\n"
                                     + "\n".join(messages))


    def _invalid(self, failed_index: np.ndarray, failed_message: np.ndarray) -> dict[str, np.ndarray]:
        record = empty_record(self.config)
        record.update(index=np.int32(-1), valid=np.bool_(False), failed_index=failed_index,
                      failed_message=failed_message)
        return record


# ------------------------------------------------------------------------------------- iteration


class GraspBatchIterator(Iterator[dict]):
    """Batches as plain numpy dicts; counts bad samples; `get_state`/`set_state` for checkpoints; close()."""

    def __init__(self, dataset: grain.IterDataset, config: PipelineConfig, split_size: int):
        self._config = config
        self._split_size = split_size
        self._iterator = iter(dataset)
        self.failed: dict[int, str] = {}  # sample index -> error message, first occurrence

    def __iter__(self) -> GraspBatchIterator:
        return self

    def __next__(self) -> dict[str, np.ndarray]:
        if self._iterator is None:
            raise StopIteration  # closed (or finished) earlier
        try:
            batch = next(self._iterator)
        except StopIteration:
            self.close()  # end of a finite pass: release grain's threads and workers now
            raise
        for index, message in zip(np.asarray(batch["failed_index"]).reshape(-1),
                                  np.asarray(batch["failed_message"]).reshape(-1, MESSAGE_BYTES)):
            if index >= 0:
                self._note_failure(int(index), _decode(message))
        # Copy out of grain's shared memory (an ndarray subclass) so its buffers are freed now, not at exit.
        return {k: v if type(v) is np.ndarray else np.array(v) for k, v in batch.items() if k not in _BOOKKEEPING}

    def _note_failure(self, index: int, message: str) -> None:
        if index in self.failed:
            return
        self.failed[index] = message
        logger.warning("skipped sample %d (replaced by the next sample of the split): %s", index, message)
        limit = self._config.max_bad_fraction * self._split_size
        if len(self.failed) > limit:
            bad = sorted(self.failed.items())
            listing = "\n".join(f"  sample {i}: {m}" for i, m in bad[:LISTED])
            if len(bad) > LISTED:
                listing += f"\n  ... and {len(bad) - LISTED} more"
            self.close()
            raise TooManyBadSamplesError(
                f"{len(self.failed)} of {self._split_size} samples failed to load, more than "
                f"max_bad_fraction={self._config.max_bad_fraction} allows:\n{listing}")

    def get_state(self) -> dict[str, Any]:
        """JSON-serialisable position of the iterator (grain's state plus the bad samples seen so far)."""
        if self._iterator is None:
            raise RuntimeError("get_state() of a closed iterator: save the state before close()")
        return {"grain": self._iterator.get_state(), "num_workers": self._config.num_workers,
                "failed": {str(k): v for k, v in self.failed.items()}}

    def set_state(self, state: dict[str, Any]) -> None:
        """Continue from `get_state()` of an iterator of the same loader config (same num_workers)."""
        if state.get("num_workers") != self._config.num_workers:
            raise ValueError(f"iterator state was saved with num_workers={state.get('num_workers')}, this loader "
                             f"has num_workers={self._config.num_workers}: grain's state is per worker")
        if self._iterator is None:
            raise RuntimeError("set_state() of a closed iterator: make a new one with iter(loader)")
        self._iterator.set_state(state["grain"])
        self.failed = {int(k): v for k, v in state.get("failed", {}).items()}

    def close(self) -> None:
        """Stop the worker processes (also done by garbage collection, but not promptly)."""
        iterator, self._iterator = self._iterator, None
        close = getattr(iterator, "close", None)
        if close is not None:
            close()  # and drop the reference: grain's __del__ must run before interpreter shutdown

    def __enter__(self) -> GraspBatchIterator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class GraspLoader:
    """What `make_loader` returns: iterable like `grain.DataLoader`; each `iter()` starts a fresh pass
    (`GraspBatchIterator`) from the first batch."""

    def __init__(self, dataset: grain.IterDataset, config: PipelineConfig, split_size: int,
                 num_batches: int | None):
        self.config = config
        self.split_size = split_size
        self.num_batches = num_batches
        self._dataset = dataset

    def __iter__(self) -> GraspBatchIterator:
        return GraspBatchIterator(self._dataset, self.config, self.split_size)

    def __len__(self) -> int:
        if self.num_batches is None:
            raise TypeError("this loader repeats forever (num_epochs=None): it has no length")
        return self.num_batches


def _seeds(seed: int) -> tuple[int, int]:
    shuffle_seed, map_seed = np.random.SeedSequence(seed).generate_state(2)
    return int(shuffle_seed), int(map_seed)


def _batches(ds: grain.MapDataset, config: PipelineConfig, num_records: int | None) -> grain.MapDataset:
    """Records -> this process's batches. One process: batches of `batch_size`. Shard i of n: rows
    [i * B/n, (i + 1) * B/n) of every global batch B. The records are mapped before the split, so each
    record's random draws come from its global position (grain seeds a `RandomMap` by the index in the
    dataset it maps) and the union of the shards is the one-process batch sequence, whatever n is. The
    dataset is lazy: a process loads only its own records."""
    if config.shard_count == 1:
        return ds.batch(config.batch_size, drop_remainder=config.drop_remainder)
    if num_records is not None:
        whole = num_records // config.batch_size * config.batch_size
        if whole != num_records and not config.drop_remainder:
            raise ValueError(f"make_loader: {num_records} records end in a partial batch of {config.batch_size}, "
                             "which cannot be split over processes: pad_remainder=True or drop_remainder=True")
        ds = ds[:whole]
    return ds.batch(config.batch_size // config.shard_count)[config.shard_index::config.shard_count]


def make_loader(reader, indices: Sequence[int] | None, config: PipelineConfig, *, train: bool) -> GraspLoader:
    """Batches of `reader`'s samples `indices` (None: all), transformed per `config`.

    Each batch is a dict of numpy arrays: 'image' (B, S, S, C) float32; 'quality', 'cos', 'sin', 'width'
    (B, S, S) float32 and 'angle_class' (B, S, S) int32 rendered after the transform; 'rectangles'
    (B, K, 4, 2) float32 in input pixels with 'num_rectangles' (B,) int32 and 'object_ids' (B, K) int32
    (-1: padding or no id); 'index' (B,) int32 sample index (-1 on padding rows); 'valid' (B,) bool (False
    only on the padding rows of `pad_remainder`).

    train=True: the config as given (augmentation, shuffle, repetition). train=False: the same input without
    augmentation, one pass in order, the last partial batch kept (or padded, with `pad_remainder`).
    """
    if not train:
        config = config.for_evaluation()
    indices = np.arange(len(reader)) if indices is None else np.asarray(indices, dtype=np.int64).reshape(-1)
    if len(indices) == 0:
        raise ValueError("make_loader: the split is empty (no sample indices)")
    if indices.min() < 0 or indices.max() >= len(reader):
        raise ValueError(f"make_loader: sample indices must lie in [0, {len(reader)}) for this reader, "
                         f"got {indices.min()}..{indices.max()}")
    shuffle_seed, map_seed = _seeds(config.seed)
    ds = grain.MapDataset.range(len(indices))
    if config.shuffle:
        ds = ds.shuffle(seed=shuffle_seed)
    ds = ds.repeat(config.num_epochs)
    num_records = None if config.num_epochs is None else len(indices) * config.num_epochs
    if num_records is not None and config.pad_remainder and not config.drop_remainder:
        padding = -num_records % config.batch_size
        if padding:
            ds = grain.MapDataset.concatenate([ds, grain.MapDataset.source([-1] * padding)])
            num_records += padding
    ds = ds.random_map(LoadRecord(reader, indices, config, augment=train, replace=train), seed=map_seed)
    ds = _batches(ds, config, num_records)
    num_batches = None
    if num_records is not None:
        num_batches = (num_records // config.batch_size if config.drop_remainder
                       else math.ceil(num_records / config.batch_size))
        if num_batches == 0:
            raise ValueError(f"make_loader: {num_records} records make no batch of {config.batch_size} with "
                             "drop_remainder=True")
    read = grain.ReadOptions(num_threads=config.read_threads,
                             prefetch_buffer_size=max(config.prefetch_batches, config.read_threads))
    it_ds = ds.to_iter_dataset(read)
    if config.num_workers > 0:
        it_ds = it_ds.mp_prefetch(grain.MultiprocessingOptions(num_workers=config.num_workers,
                                                               per_worker_buffer_size=config.prefetch_batches))
    return GraspLoader(it_ds, config, len(indices), num_batches)
