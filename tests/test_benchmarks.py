"""Smoke runs of the benchmark scripts (--quick) in subprocesses: they finish, their JSON has every section, and
its figures agree with each other (images/s = batch / median step, ratios = quotients of the medians) and with
the tables they print."""

import json
import os
import pathlib
import subprocess
import sys

import pytest

BENCH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks"
STATS = {"median_ms", "q1_ms", "q3_ms", "min_ms", "max_ms", "repeats"}
IMPLS = {"jax", "torch-nchw", "torch-channels_last"}
ENV_KEYS = {"device", "cores", "allocator", "jax", "jaxlib", "flax", "torch", "torch_threads"}


def run_quick(script: str, tmp_path) -> tuple[dict, str]:
    pytest.importorskip("torch")
    out = tmp_path / f"{script}.json"
    env = dict(os.environ)  # with the session's XLA cache (conftest): reruns skip compiles
    # One torch thread: the smoke run must not depend on the machine being idle (2 OpenMP threads on a busy
    # 2-core machine stall for seconds).
    proc = subprocess.run([sys.executable, str(BENCH / f"{script}.py"), "--quick", "--threads", "1", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"wrote {out}" in proc.stdout
    for word in ("device", "cores", "allocator", "jax", "jaxlib", "flax", "torch"):
        assert word in proc.stdout
    return json.loads(out.read_text()), proc.stdout


def _check_step_figures(row: dict) -> None:
    """images/s of each implementation = batch / its median time; best torch = the fastest torch; the jax
    ratio = the quotient of the two medians."""
    st = row["stats"]
    for impl, v in st.items():
        assert row["images_per_s"][impl] == pytest.approx(row["batch"] * 1e3 / v["median_ms"], rel=1e-9), impl
        assert v["min_ms"] <= v["q1_ms"] <= v["median_ms"] <= v["q3_ms"] <= v["max_ms"], impl
    torch_impls = [k for k in st if k.startswith("torch")]
    assert row["best_torch"] == min(torch_impls, key=lambda k: st[k]["median_ms"])
    best = st[row["best_torch"]]["median_ms"]
    assert row["ratio_jax_over_best_torch"] == pytest.approx(st["jax"]["median_ms"] / best)


def _printed_row(stdout: str, *first_cells: str) -> list[str]:
    """The cells of the one printed table row that starts with these cells."""
    rows = [line.split() for line in stdout.splitlines() if line.split()[:len(first_cells)] == list(first_cells)]
    assert len(rows) == 1, (first_cells, rows)
    return rows[0]


def test_inference_quick(tmp_path):
    r, stdout = run_quick("inference", tmp_path)
    assert r["benchmark"] == "inference" and r["quick"] is True
    assert ENV_KEYS <= set(r["environment"]) and r["environment"]["torch_threads"] == 1
    assert r["matmul"]["flops_per_s"] > 1e8
    assert [(row["network"], row["batch"]) for row in r["forward"]] == [("squeezenet", 1), ("squeezenet", 2)]
    for row in r["forward"]:
        # the forward with BatchNorms folded (as GraspDetector runs it), and split over the host devices
        impls = IMPLS | {"jax-folded"} | ({"jax-mesh"} if row["jax_mesh_devices"] > 1 else set())
        assert row["jax_mesh_devices"] == (min(2, len(os.sched_getaffinity(0))) if row["batch"] == 2 else 1)
        assert set(row["stats"]) == impls and all(STATS <= set(v) for v in row["stats"].values())
        assert set(row["images_per_s"]) == impls
        assert row["compile_s"] > 0 and row["flops_per_image"] > 1e6
        _check_step_figures(row)
        best = row["stats"][row["best_torch"]]["median_ms"]
        ratio = {impl: row[f"ratio_{impl.replace('-', '_')}_over_best_torch"] for impl in impls - IMPLS | {"jax"}}
        for impl, value in ratio.items():
            assert value == pytest.approx(row["stats"][impl]["median_ms"] / best), impl
        jax_s = row["stats"]["jax"]["median_ms"] / 1e3
        assert row["jax_fraction_of_matmul"] == pytest.approx(
            row["flops_per_image"] * row["batch"] / jax_s / r["matmul"]["flops_per_s"])
        assert row["max_abs_diff_jax_torch"] < 1e-3  # the same weights in both libraries
        assert row["max_abs_diff_jax_folded_torch"] < 1e-3
        for impl, v in row["stats"].items():  # the printed table: network, B, impl, median .. max, img/s, ratio
            cells = _printed_row(stdout, row["network"], str(row["batch"]), impl)
            assert cells[3:9] == [f"{v[k]:.2f}" for k in ("median_ms", "q1_ms", "q3_ms", "min_ms", "max_ms")] + [
                f"{row['images_per_s'][impl]:.1f}"], (impl, cells)
            if impl in ratio:
                assert cells[9] == f"{ratio[impl]:.2f}", (impl, cells)
    dec = r["decode"]
    assert {"host (scipy)", "device float64", "device float32"} <= set(dec["per_image"])
    assert dec["device_float64_matches_host"] is True
    assert "rows" in r["detect"] or "skipped" in r["detect"]
    if "rows" in r["detect"]:
        assert "error" not in r["detect"], r["detect"].get("error")
        assert r["detect"]["rows"] and STATS <= set(r["detect"]["rows"][0])
    assert [(s["height"], s["width"]) for s in r["scaling"]] == [(32, 32), (64, 64)]
    (detector,) = r["detector"]  # the recipe's head (quick: on squeezenet), folded, against channels_last
    assert detector["network"] == "recipe:squeezenet"
    assert detector["ratio_jax_folded_over_torch_channels_last"] == pytest.approx(
        detector["stats"]["jax-folded"]["median_ms"] / detector["stats"]["torch-channels_last"]["median_ms"])
    m = r["malloc"]["configs"]
    assert set(m) == {"stock glibc", "env MALLOC_*", "mallopt in-process"}
    assert m["stock glibc"]["allocator"] == "glibc (defaults)"
    assert m["env MALLOC_*"]["allocator"].startswith("glibc, env MALLOC_MMAP_MAX_=0")
    assert m["mallopt in-process"]["allocator"].startswith("glibc, mallopt(M_MMAP_MAX=0")
    assert all(c["jax_ms"] > 0 and c["torch_nchw_ms"] > 0 for c in m.values())


def test_train_throughput_quick(tmp_path):
    r, stdout = run_quick("train_throughput", tmp_path)
    assert r["benchmark"] == "train_throughput" and ENV_KEYS <= set(r["environment"])
    (row,) = r["train_step"]
    # The script starts one XLA host device per core: 'jax' splits the batch of 2 over them (48 px: `fit`'s
    # rule splits; --quick leaves out the same step on one device), and on 2 cores the same step runs in 2
    # processes of one core each, JAX (jax.distributed) and torch DDP (all absent on a 1-core machine).
    cores = len(os.sched_getaffinity(0))
    several = {"jax-2-processes", "torch-ddp-2-processes"} if cores == 2 else set()
    assert row["jax_devices"] == min(2, cores) and row["network"] == "squeezenet"
    assert (row["size"], row["batch"]) == (48, 2)
    assert set(row["stats"]) == IMPLS | several | {"torch-channels_last-bf16"} == set(row["images_per_s"])
    assert row["compile_s"] > 0
    _check_step_figures(row)
    ips = row["images_per_s"]
    assert row["best_jax"] == max((k for k in ips if k.startswith("jax")), key=ips.get)
    assert row["ratio_best_jax_over_best_torch"] == pytest.approx(
        row["stats"][row["best_jax"]]["median_ms"] / row["stats"][row["best_torch"]]["median_ms"])
    # torch's mixed precision is timed beside the float32 rows but is never the float32 comparison's 'best torch'
    assert row["best_torch"] in IMPLS | {"torch-ddp-2-processes"}
    assert row["ratio_best_jax_over_torch_bf16"] == pytest.approx(
        row["stats"][row["best_jax"]]["median_ms"] / row["stats"]["torch-channels_last-bf16"]["median_ms"])
    assert [p["workers"] for p in r["pipeline"]] == [0, 1, 2]
    for p in r["pipeline"]:  # data-bound exactly when the loader delivers fewer images/s than the best JAX step
        assert p["images_per_s"] > 0 and p["input_size"] == row["size"]
        assert p["jax_step_images_per_s_best"] == ips["jax"]
        assert p["bound"] == ("data" if p["images_per_s"] < ips["jax"] else "compute")
        assert f"{p['input_size']}px/{p['workers']}w: {p['bound']}" in stdout


def test_gpu_quick(tmp_path):
    """benchmarks/gpu.sh's run (the recipe's network, here squeezenet with its head at 64 px) on the CPU."""
    pytest.importorskip("torch")
    out = tmp_path / "gpu.json"
    proc = subprocess.run(["bash", str(BENCH / "gpu.sh"), "--quick", "--threads", "1", "--out", str(out)],
                          env={**os.environ, "PYTHON": sys.executable},  # this interpreter, venv or not
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["benchmark"] == "gpu" and ENV_KEYS <= set(r["environment"]) and not r["skipped"]
    assert [(row["what"], row["batch"]) for row in r["rows"]] == [("forward", 1), ("forward", 2), ("train", 2)]
    for row in r["rows"]:
        jax_impl = "jax" if row["what"] == "train" else "jax-folded"
        assert set(row["stats"]) == {jax_impl, "torch-nchw", "torch-channels_last"} and row["compile_s"] > 0
        assert all(STATS <= set(v) for v in row["stats"].values())
        for impl, v in row["stats"].items():  # printed: what, B, impl, median, q1, q3, img/s = B / median
            cells = _printed_row(proc.stdout, row["what"], str(row["batch"]), impl)
            assert cells[3:7] == [f"{v['median_ms']:.2f}", f"{v['q1_ms']:.2f}", f"{v['q3_ms']:.2f}",
                                  f"{row['batch'] / v['median_ms'] * 1e3:.1f}"], (impl, cells)
            assert cells[-1] == str(v["repeats"])
    assert "wrote" in proc.stdout and "img/s" in proc.stdout


def test_layer_choices_quick(tmp_path):
    """benchmarks/layer_choices.py: each layer against the version it replaced (--quick: pooling in the train
    step, the spatial conv in the batch-1 forward); the printed speed-up is the quotient of the medians."""
    out = tmp_path / "layer_choices.json"
    proc = subprocess.run([sys.executable, str(BENCH / "layer_choices.py"), "--quick", "--out", str(out)],
                          env=dict(os.environ), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["benchmark"] == "layer_choices" and ENV_KEYS - {"torch_threads"} <= set(r["environment"])
    assert [(row["choice"], row["what"]) for row in r["rows"]] == [
        ("pooling", "train step, 48 px, batch 2, 1 device(s), squeezenet"), ("spatial conv", "forward, 48 px, batch 1")]
    for row in r["rows"]:
        other = {"pooling": "nn.max_pool", "spatial conv": "XLA conv"}[row["choice"]]
        assert list(row["stats"]) == ["the network's", other]
        ours, theirs = (row["stats"][n]["median_ms"] for n in row["stats"])
        assert row["speedup"] == pytest.approx(theirs / ours)
        assert f"{other} / the network's: {theirs / ours:.2f}x" in proc.stdout


def test_decoding_benchmark_scores_each_map_it_names():
    """benchmarks/decoding.py: the quality map peaks off the grasp, the grasp probability on it; the flipped
    input's maps (mirrored, classes mirrored) agree, so the flip average keeps the grasp."""
    import numpy as np

    from benchmarks import decoding
    from jaxgrasp.decode import mirrored_classes
    from jaxgrasp.grasp import NUM_ANGLE_CLASSES, Grasp, angle_to_class, render_grasp_maps

    truth = Grasp(40, 24, 0.35, 16, 8)
    target = render_grasp_maps(truth.to_rectangle()[None], (48, 64))
    quality = np.zeros((48, 64))
    quality[30:36, 12:18] = 0.9  # a confident quality peak away from the grasp
    logits = np.zeros((48, 64, NUM_ANGLE_CLASSES))
    logits[..., 0] = 4.0
    logits[target["quality"] > 0, angle_to_class(0.35)] = 8.0
    outputs = {"quality": quality[None, ..., None], "width": target["width"][None, ..., None],
               "angle_logits": logits[None]}
    mirrored = {"quality": quality[None, :, ::-1, None], "width": target["width"][None, :, ::-1, None],
                "angle_logits": logits[None, :, ::-1][..., mirrored_classes()]}
    scores = decoding.score_batch(outputs, mirrored, truth.to_rectangle()[None, None], np.array([1]), min_distance=4)
    assert scores == {"quality map": [False], "grasp probability": [True], "grasp probability + flip": [True]}
