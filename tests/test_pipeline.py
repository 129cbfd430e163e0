"""jaxgrasp.data.pipeline: fixed-shape batches, determinism across worker counts, resumable state, bad samples."""

import dataclasses
import json
import logging

import numpy as np
import pytest

from jaxgrasp.data.config import PipelineConfig
from jaxgrasp.data.pipeline import MAX_ATTEMPTS, TooManyBadSamplesError, make_loader
from jaxgrasp.data.sample import DataError, GraspSample
from jaxgrasp.data.transforms import transform_sample
from jaxgrasp.grasp import Grasp

H, W = 72, 96


class MemoryReader:
    """A picklable in-memory reader (grain's spawned workers import it from this module)."""

    def __init__(self, count=12, bad=()):
        self.count = count
        self.bad = frozenset(bad)
        self.names = [f"01/pcd{100 + i:04d}" for i in range(count)]

    def __len__(self):
        return self.count

    def paths(self, i):
        return {"grasps": f"/data/{self.names[i]}cpos.txt"}

    def __getitem__(self, i):
        if i in self.bad:
            raise DataError(f"/data/{self.names[i]}d.tiff: cannot decode the depth image (corrupt)")
        rng = np.random.default_rng(i)
        rects = np.stack([Grasp(W / 2 + rng.uniform(-12, 12), H / 2 + rng.uniform(-12, 12), rng.uniform(-1.5, 1.5),
                                rng.uniform(20, 30), 8).to_rectangle() for _ in range(1 + i % 3)])
        return GraspSample(name=self.names[i], rectangles=rects,
                           rgb=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                           depth=(0.6 + 0.1 * rng.random((H, W))).astype(np.float32),
                           object_ids=np.arange(len(rects)), paths=self.paths(i))


def cfg(**kw):
    base = dict(input_size=48, crop_size=64, use_rgb=True, batch_size=4, max_rectangles=5, rotate="random",
                zoom_range=(0.6, 1.0), flip=True, noise_std=0.01, seed=3, read_threads=0)
    base.update(kw)
    return PipelineConfig(**base)


def take(loader, n, state_after=None):
    batches, state = [], None
    with iter(loader) as it:
        for i in range(n):
            batches.append(next(it))
            if state_after is not None and i + 1 == state_after:
                state = it.get_state()
    return batches, state


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.keys() == y.keys()
        for k in x:
            assert np.array_equal(x[k], y[k]), k


def test_batch_has_fixed_shapes_and_dtypes():
    (batch,), _ = take(make_loader(MemoryReader(), None, cfg(), train=True), 1)
    expected = {"image": ((4, 48, 48, 4), np.float32), "quality": ((4, 48, 48), np.float32),
                "cos": ((4, 48, 48), np.float32), "sin": ((4, 48, 48), np.float32),
                "width": ((4, 48, 48), np.float32), "angle_class": ((4, 48, 48), np.int32),
                "rectangles": ((4, 5, 4, 2), np.float32), "num_rectangles": ((4,), np.int32),
                "object_ids": ((4, 5), np.int32), "index": ((4,), np.int32), "valid": ((4,), np.bool_)}
    assert {k: (v.shape, v.dtype) for k, v in batch.items()} == expected
    assert type(batch["image"]) is np.ndarray and batch["valid"].all()


def test_evaluation_is_one_ordered_unaugmented_pass():
    reader = MemoryReader(10)
    loader = make_loader(reader, np.arange(2, 9), cfg(), train=False)
    batches = list(loader)
    assert len(loader) == 2 and [b["index"].tolist() for b in batches] == [[2, 3, 4, 5], [6, 7, 8]]
    plain = transform_sample(reader[6], cfg().for_evaluation(), None, augment=False)
    assert np.array_equal(batches[1]["image"][0], plain["image"])
    assert np.array_equal(batches[1]["quality"][0], plain["quality"])


def test_pad_remainder_keeps_the_batch_shape_and_marks_padding_invalid():
    batches = list(make_loader(MemoryReader(10), np.arange(2, 9), cfg(pad_remainder=True), train=False))
    last = batches[-1]
    assert last["image"].shape[0] == 4
    assert last["valid"].tolist() == [True, True, True, False] and last["index"].tolist() == [6, 7, 8, -1]
    assert not last["image"][3].any() and last["num_rectangles"][3] == 0


def test_training_batches_depend_only_on_the_seed():
    reader = MemoryReader()
    a, _ = take(make_loader(reader, None, cfg(), train=True), 4)
    b, _ = take(make_loader(reader, None, cfg(), train=True), 4)
    c, _ = take(make_loader(reader, None, cfg(seed=4), train=True), 4)
    assert_same(a, b)
    assert not np.array_equal(a[0]["image"], c[0]["image"])
    # shuffled: every index once per epoch of 12 samples = 3 batches
    assert sorted(np.concatenate([x["index"] for x in a[:3]]).tolist()) == list(range(12))
    # the same sample in the next epoch gets another augmentation
    index = a[3]["index"][0]
    earlier = [x["image"][j] for x in a[:3] for j in np.flatnonzero(x["index"] == index)]
    assert len(earlier) == 1 and not np.array_equal(earlier[0], a[3]["image"][0])


def test_finite_epochs_and_drop_remainder():
    loader = make_loader(MemoryReader(10), None, cfg(num_epochs=2, drop_remainder=True), train=True)
    assert len(loader) == 5 and len(list(loader)) == 5
    loader = make_loader(MemoryReader(10), None, cfg(num_epochs=1, drop_remainder=False), train=True)
    assert [len(b["index"]) for b in loader] == [4, 4, 2]


def test_resumed_iterator_sees_the_batches_it_would_have_seen():
    reader = MemoryReader()
    loader = make_loader(reader, None, cfg(), train=True)
    batches, state = take(loader, 5, state_after=2)
    with iter(make_loader(reader, None, cfg(), train=True)) as it:
        it.set_state(json.loads(json.dumps(state)))  # the state survives a JSON checkpoint
        rest = [next(it) for _ in range(3)]
    assert_same(batches[2:], rest)


def test_workers_give_the_batches_of_the_main_process_and_resume(caplog):
    reader = MemoryReader(bad={5})
    serial, _ = take(make_loader(reader, None, cfg(num_workers=0, max_bad_fraction=0.2), train=True), 5)
    config = cfg(num_workers=2, max_bad_fraction=0.2)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="jaxgrasp.data.pipeline"):
        parallel, state = take(make_loader(reader, None, config, train=True), 5, state_after=2)
    assert_same(serial, parallel)
    # counted in the parent, once, though 20 records (two epochs) met sample 5 twice
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "pcd0105" in warnings[0] and "cannot decode the depth image" in warnings[0]
    assert state["failed"] and "5" in state["failed"]
    with iter(make_loader(reader, None, config, train=True)) as it:
        it.set_state(json.loads(json.dumps(state)))
        rest = [next(it) for _ in range(3)]
    assert_same(parallel[2:], rest)
    with iter(make_loader(reader, None, cfg(num_workers=0), train=True)) as it:
        with pytest.raises(ValueError, match="num_workers=2"):
            it.set_state(state)


@pytest.mark.parametrize("num_workers", [0])  # with workers: test_workers_give_the_batches_of_the_main_process...
def test_bad_samples_are_replaced_logged_once_and_counted(num_workers, caplog):
    reader = MemoryReader(12, bad={3, 7})
    loader = make_loader(reader, None, cfg(num_workers=num_workers, max_bad_fraction=0.2, num_epochs=2), train=True)
    with caplog.at_level(logging.WARNING, logger="jaxgrasp.data.pipeline"):
        with iter(loader) as it:
            batches = list(it)
            failed = dict(it.failed)
    assert sorted(failed) == [3, 7]
    assert "/data/01/pcd0103d.tiff" in failed[3] and "DataError" in failed[3]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2 and all("pcd0107" in r.getMessage() or "pcd0103" in r.getMessage() for r in warnings)
    indices = np.concatenate([b["index"] for b in batches])
    assert len(indices) == 24 and not set(indices.tolist()) & {3, 7}
    assert all(b["image"].shape[0] == 4 for b in batches)


@pytest.mark.parametrize("num_workers", [0, 2])
def test_too_many_bad_samples_stop_the_run_naming_them(num_workers):
    reader = MemoryReader(10, bad={1, 4, 8})
    loader = make_loader(reader, None, cfg(num_workers=num_workers, max_bad_fraction=0.2, shuffle=False), train=True)
    with pytest.raises(TooManyBadSamplesError, match=r"3 of 10 samples failed") as info:
        with iter(loader) as it:
            for _ in range(10):
                next(it)
    assert all(f"pcd010{i}" in str(info.value) for i in (1, 4, 8))


def test_a_run_of_consecutive_failures_is_an_error():
    reader = MemoryReader(12, bad=set(range(MAX_ATTEMPTS)))
    loader = make_loader(reader, None, cfg(shuffle=False, max_bad_fraction=1.0), train=True)
    with pytest.raises(TooManyBadSamplesError, match=f"{MAX_ATTEMPTS} consecutive"):
        take(loader, 1)


def test_config_is_validated():
    with pytest.raises(ValueError, match="crop="):
        PipelineConfig(crop="middle")
    with pytest.raises(ValueError, match="rotate="):
        PipelineConfig(rotate="45")
    with pytest.raises(ValueError, match="both False"):
        PipelineConfig(use_depth=False, use_rgb=False)
    with pytest.raises(ValueError, match="indices"):
        make_loader(MemoryReader(4), [0, 9], cfg(), train=True)
    assert dataclasses.replace(cfg(), use_rgb=False).in_channels == 1


def test_real_cornell_samples_make_a_batch(real_data):
    from jaxgrasp.data import CornellReader

    reader = CornellReader(real_data / "cornell", use_rgb=True)
    config = PipelineConfig(input_size=96, crop_size=300, use_rgb=True, batch_size=2, read_threads=0)
    (batch,) = list(make_loader(reader, None, config, train=False))
    assert batch["image"].shape == (2, 96, 96, 4) and np.isfinite(batch["image"]).all()
    assert batch["num_rectangles"].tolist() == [3, 3] and (batch["quality"].sum(axis=(1, 2)) > 0).all()
    assert np.abs(batch["image"][..., 0]).max() <= 1.0


def test_shards_of_every_batch_make_the_one_process_batches():
    """Shard i of n holds rows [i*B/n, (i+1)*B/n) of each global batch, with the same random draws (a run of
    several processes); the state of one shard's iterator resumes every shard (they advance together)."""
    reader = MemoryReader()
    whole, _ = take(make_loader(reader, None, cfg(), train=True), 4)
    shards = [take(make_loader(reader, None, cfg(shard_index=i, shard_count=2), train=True), 4, state_after=2)
              for i in range(2)]
    for b, batch in enumerate(whole):
        for key, value in batch.items():
            np.testing.assert_array_equal(np.concatenate([s[0][b][key] for s in shards]), value, err_msg=key)
    assert shards[0][1] == shards[1][1]
    with iter(make_loader(reader, None, cfg(shard_index=1, shard_count=2), train=True)) as it:
        it.set_state(shards[0][1])
        np.testing.assert_array_equal(next(it)["image"], shards[1][0][2]["image"])
    evaluation = cfg(batch_size=8, pad_remainder=True)  # 12 samples: one full batch and one padded
    loaders = [make_loader(reader, None, dataclasses.replace(evaluation, shard_index=i, shard_count=2), train=False)
               for i in range(2)]
    whole = list(make_loader(reader, None, evaluation, train=False))
    parts = [list(loader) for loader in loaders]
    assert len(loaders[0]) == len(whole) == len(parts[0]) == len(parts[1]) == 2
    for b, batch in enumerate(whole):
        np.testing.assert_array_equal(np.concatenate([p[b]["index"] for p in parts]), batch["index"])
    with pytest.raises(ValueError, match="partial batch"):
        make_loader(reader, None, dataclasses.replace(evaluation, pad_remainder=False, shard_count=2), train=False)
