"""Training throughput: the jit train step against the torch mirror's, and the grain input pipeline.

    python benchmarks/train_throughput.py            # the full run (several rows of 6 implementations: tens of minutes)
    python benchmarks/train_throughput.py --quick    # tiny sizes, 2 steps, only `fit`'s mesh: a smoke run

Measures images per second of

- the recipe's train step (`_train.py`: TrainConfig's network, class head, conv10 of 32, `grasp_loss` with
  grasp_weight 40; Adam; state from `create_state` on the mesh of `make_mesh`, as `fit` builds them) against
  the torch mirror's step (same weights, train mode, Adam, the same loss terms) in NCHW and channels_last (and
  channels_last under torch's bfloat16 autocast, shown but not 'best torch': the JAX rows are float32), batch
  8 and 32 at 128, 224 and 300 px, interleaved after warm-up, plus the compile time and each row's peak memory.
  Each (size, batch) row runs in a child process of its own. Like the training entry points, the script starts
  XLA with one host device per core (`jaxgrasp.runtime.configure_cpu`): 'jax' is the mesh `fit` chooses
  (`devices_for_batch`), 'jax-1-device' / 'jax-2-devices' the other layout. Then the same step in one process
  per core (`train.launch`, each pinned to its core): 'jax-N-processes' (jax.distributed, gloo) and
  'torch-ddp-N-processes' (DistributedDataParallel, gloo, channels_last);
- the grain pipeline (`jaxgrasp.data.pipeline.make_loader` over the default synthetic data set, training
  augmentation, as `training.data.dataset_and_split` / `PipelineConfig.from_train` set it up) with 0, 1 and 2 worker
  processes, so that one sees whether data or compute bounds training.

Writes JSON (default benchmarks/results/train_throughput.json). Grain workers are spawned processes: this
file keeps its work under the `if __name__ == "__main__":` guard.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import environment, finish, interleaved, print_environment, stats_ms, table  # noqa: E402

from jaxgrasp import runtime  # noqa: E402  (imports neither JAX nor torch)

TORCH_LAYOUTS = ("nchw", "channels_last")
# torch's mixed precision: shown beside the others but not 'best torch', which is at the JAX rows' float32
BF16_ROW = "torch-channels_last-bf16"


@dataclasses.dataclass(frozen=True)
class Settings:
    network: str | None = None  # the recipe's (TrainConfig's defaults: cbam-aspp-squeezenet, class head, conv10 32)
    sizes: tuple[int, ...] = (128, 224, 300)
    batches: tuple[int, ...] = (8, 32)
    repeats: int = 3
    warmup: int = 1
    workers: tuple[int, ...] = (0, 1, 2)
    pipeline_sizes: tuple[int, ...] = (128, 300)
    pipeline_batch: int = 8
    pipeline_batches: int = 12  # timed batches per worker count, after the first
    synthetic_count: int = 300  # TrainConfig's default data set (generated once into the cache)
    other_meshes: bool = True  # also 'jax-1-device' / 'jax-2-devices' where `fit` would choose the other


QUICK = Settings(network="squeezenet", sizes=(48,), batches=(2,), repeats=2, warmup=1, workers=(0, 1, 2),
                 pipeline_sizes=(48,), pipeline_batch=2, pipeline_batches=2, synthetic_count=8, other_meshes=False)


# ------------------------------------------------------------------------------------------ train steps
def train_timers(network: str | None, batch: int, size: int, other_meshes: bool = True) -> tuple[dict, float, int]:
    """Blocking one-step calls ('jax' on the mesh `fit` would choose, 'jax-1-device' and 'jax-2-devices' where
    they differ from it, 'torch-nchw', 'torch-channels_last'), the JAX step's compile seconds and the
    devices 'jax' splits the batch over."""
    import jax
    from _train import jax_step, recipe_model, synthetic_batch, torch_net, torch_step

    from jaxgrasp import models
    from jaxgrasp.training.state import devices_for_batch, make_mesh

    model, loss, grasp_weight = recipe_model(network)
    variables = models.random_variables(model, 0)
    data = synthetic_batch(batch, size)
    n_dev = devices_for_batch(batch, len(jax.devices()))
    meshes = [("jax", n_dev)] + [(f"jax-{n}-device{'s' if n > 1 else ''}", n) for n in (1, 2)
                                  if other_meshes and n != n_dev and n <= len(jax.devices()) and batch % n == 0]
    jax_fns, compile_s = {}, None
    for name, n in meshes:
        run, seconds, _ = jax_step(model, loss, data, make_mesh(n), variables)
        compile_s = compile_s or seconds
        jax_fns[name] = run
    torch_fns = {f"torch-{layout}": torch_step(torch_net(model, variables, layout), data, grasp_weight, layout)
                 for layout in TORCH_LAYOUTS}
    torch_fns[BF16_ROW] = torch_step(torch_net(model, variables, "channels_last"), data, grasp_weight,
                                     "channels_last", bfloat16=True)
    return {**jax_fns, **torch_fns}, compile_s, n_dev


def measure_config(s: Settings, size: int, batch: int) -> dict:
    """One (size, batch) row, measured in this process; also its peak resident memory."""
    import resource

    fns, compile_s, n_dev = train_timers(s.network, batch, size, s.other_meshes)
    st = {k: stats_ms(v) for k, v in interleaved(fns, s.repeats, s.warmup).items()}
    return {"network": s.network or "recipe", "size": size, "batch": batch, "compile_s": compile_s, "stats": st,
            "jax_devices": n_dev, "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}


def summarise(row: dict) -> dict:
    """images/s of each implementation, the best JAX and the best torch one, and their step-time ratio."""
    st, batch = row["stats"], row["batch"]
    row["images_per_s"] = ips = {k: batch / (v["median_ms"] / 1e3) for k, v in st.items()}
    row["best_torch"] = best_torch = max((k for k in ips if k.startswith("torch") and k != BF16_ROW), key=ips.get)
    row["best_jax"] = best_jax = max((k for k in ips if k.startswith("jax")), key=ips.get)
    row["ratio_jax_over_best_torch"] = st["jax"]["median_ms"] / st[best_torch]["median_ms"]
    row["ratio_best_jax_over_best_torch"] = st[best_jax]["median_ms"] / st[best_torch]["median_ms"]
    if BF16_ROW in st:
        row["ratio_best_jax_over_torch_bf16"] = st[best_jax]["median_ms"] / st[BF16_ROW]["median_ms"]
    return row


# ------------------------------------------------------------------------------------ several processes
def process_child(kind: str, s: Settings, size: int, batch: int, out: str) -> None:
    """One of the processes of a 'jax-N-processes' (jax.distributed, gloo) or 'torch-ddp-N-processes' (torch
    DistributedDataParallel, gloo, channels_last) row, started by `train.launch` (JAXGRASP_* variables, one
    core each): its rows of the batch, the same step; process 0 writes the timings to `out`."""
    from _train import jax_step, recipe_model, synthetic_batch, torch_net, torch_step

    from jaxgrasp import models
    from jaxgrasp.training import distributed

    group = distributed.group_from()
    rank, count = group.process_id, group.num_processes
    if kind == "jax":
        distributed.initialize(group)  # before any JAX computation
    model, loss, grasp_weight = recipe_model(s.network)
    variables = models.random_variables(model, 0)
    rows = batch // count
    data = {k: v[rank * rows:(rank + 1) * rows] for k, v in synthetic_batch(batch, size).items()}
    compile_s = None
    if kind == "jax":
        from jaxgrasp.training.state import make_mesh

        run, compile_s, _ = jax_step(model, loss, data, make_mesh(), variables)
    else:
        import torch
        import torch.distributed as dist

        torch.set_num_threads(runtime.cpu_count())
        dist.init_process_group("gloo", init_method=f"tcp://{group.coordinator}", rank=rank, world_size=count)
        net = torch.nn.parallel.DistributedDataParallel(torch_net(model, variables, "channels_last"))
        run = torch_step(net, data, grasp_weight, "channels_last")
    seconds = interleaved({"run": run}, s.repeats, s.warmup)["run"]
    if rank == 0:
        pathlib.Path(out).write_text(json.dumps({"stats": stats_ms(seconds), "compile_s": compile_s}))


def process_rows(s: Settings, size: int, batch: int, child_args: list[str], tmp: pathlib.Path) -> dict:
    """The rows of N processes x 1 core (N = the cores, when the batch splits N ways): {name: stats}."""
    from jaxgrasp.commands.launch import launch

    n = runtime.cpu_count()
    if n < 2 or batch % n:
        return {}
    flags = " ".join(f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(runtime.HOST_DEVICE_FLAG))
    env = {"XLA_FLAGS": flags, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    found = {}
    for kind, name in (("jax", f"jax-{n}-processes"), ("torch", f"torch-ddp-{n}-processes")):
        out = tmp / f"{kind}.json"
        status = launch(["benchmarks.train_throughput", "--process-child", kind, str(size), str(batch), "--out",
                         str(out), *child_args], n, env=env, say=lambda *a, **k: None)
        if status == 0 and out.exists():
            found[name] = json.loads(out.read_text())["stats"]
        else:
            print(f"  size {size}, batch {batch}: {name} failed (exit status {status})", flush=True)
    return found


def train_section(s: Settings, child_args: list[str]) -> list[dict]:
    """Each (size, batch) in a child process of its own, so that a row that runs out of memory (300 px at
    batch 32 needs more than 24 GiB: XLA alone asks for 9.6 GiB of temporaries) becomes a row with the error
    and the run goes on, and each row starts with the memory of the ones before it given back; then the
    same step in N processes (JAX and torch DDP)."""
    import subprocess
    import tempfile

    rows = []
    for size in s.sizes:
        for batch in s.batches:
            with tempfile.TemporaryDirectory() as tmp:
                out = pathlib.Path(tmp) / "row.json"
                cmd = [sys.executable, __file__, "--one", str(size), str(batch), "--out", str(out), *child_args]
                print(f"  size {size}, batch {batch}: child process", flush=True)
                proc = subprocess.run(cmd, stderr=subprocess.PIPE, text=True)
                if proc.returncode == 0 and out.exists():
                    row = json.loads(out.read_text())
                    row["stats"].update(process_rows(s, size, batch, child_args, pathlib.Path(tmp)))
                    rows.append(summarise(row))
                    continue
            why = (f"killed by signal {-proc.returncode} (9: most likely out of memory)" if proc.returncode < 0
                   else f"exit status {proc.returncode}: {proc.stderr.strip().splitlines()[-1:]}")
            print(f"  size {size}, batch {batch}: {why}", flush=True)
            rows.append({"network": s.network or "recipe", "size": size, "batch": batch, "error": why})
    return rows


# ------------------------------------------------------------------------------------------ pipeline
def pipeline_section(s: Settings) -> list[dict]:
    """Images per second of the training loader at each worker count (the first batch, which includes
    starting the workers, is timed apart)."""
    from jaxgrasp.data.config import PipelineConfig
    from jaxgrasp.data.pipeline import make_loader
    from jaxgrasp.training.config import TrainConfig
    from jaxgrasp.training.data import dataset_and_split

    rows = []
    for size in s.pipeline_sizes:
        for workers in s.workers:
            config = TrainConfig(synthetic_count=s.synthetic_count, input_size=size, batch_size=s.pipeline_batch,
                                 num_workers=workers, progress=False)
            reader, split = dataset_and_split(config, say=lambda m: print(f"  {m}"))
            loader = make_loader(reader, split.indices(reader, "train"), PipelineConfig.from_train(config), train=True)
            start = time.perf_counter()
            it = iter(loader)
            try:
                next(it)
                first = time.perf_counter() - start
                start = time.perf_counter()
                for _ in range(s.pipeline_batches):
                    next(it)
                seconds = time.perf_counter() - start
            finally:
                it.close()
            rows.append({"input_size": size, "workers": workers, "batch": s.pipeline_batch,
                         "batches": s.pipeline_batches, "first_batch_s": first,
                         "images_per_s": s.pipeline_batches * s.pipeline_batch / seconds,
                         "dataset": f"synthetic, {len(reader)} scenes"})
    return rows


# ------------------------------------------------------------------------------------------ main
def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes and 2 steps: a smoke run")
    parser.add_argument("--out", default=None,
                        help="JSON path (default benchmarks/results/train_throughput[-quick].json)")
    parser.add_argument("--repeats", type=int, default=None, help="timed steps per measurement")
    parser.add_argument("--no-tune", action="store_true", help="leave glibc malloc as it is (no mallopt)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: the cores; XLA always uses one per core)")
    parser.add_argument("--skip-pipeline", action="store_true", help="skip the grain pipeline section")
    parser.add_argument("--batches", type=int, nargs="+", default=None, help="train-step batch sizes (default 8 32)")
    parser.add_argument("--sizes", type=int, nargs="+", default=None, help="train-step input sizes (default 300 128)")
    parser.add_argument("--process-child", nargs=3, default=None, help=argparse.SUPPRESS)  # one of N processes
    parser.add_argument("--one", type=int, nargs=2, metavar=("SIZE", "BATCH"), default=None,
                        help=argparse.SUPPRESS)  # the child process of one train-step row: writes it to --out
    args = parser.parse_args(argv)

    # As the training entry points do: one XLA host device per core (the 'jax' rows split the batch over
    # them, 'jax-1-device' is the same step on one) and, unless --no-tune, glibc malloc tuned, all before JAX
    # and torch start. JAXGRASP_NO_TUNING=1 turns both off.
    runtime.configure_cpu(tune_malloc=not args.no_tune)
    import torch

    torch.set_num_threads(args.threads or runtime.cpu_count())
    s = QUICK if args.quick else Settings()
    if args.repeats:
        s = dataclasses.replace(s, repeats=args.repeats)
    if args.batches:
        s = dataclasses.replace(s, batches=tuple(args.batches))
    if args.sizes:
        s = dataclasses.replace(s, sizes=tuple(args.sizes))
    if args.process_child:
        kind, size, batch = args.process_child
        return process_child(kind, s, int(size), int(batch), args.out)
    if args.one:
        row = measure_config(s, *args.one)
        pathlib.Path(args.out).write_text(json.dumps(row))
        return row
    child_args = [f"--repeats={s.repeats}"] + [flag for flag, on in [("--quick", args.quick),
                                                                       ("--no-tune", args.no_tune)] if on]
    if args.threads:
        child_args.append(f"--threads={args.threads}")
    env = environment(runtime.allocator_description())
    print_environment(env)
    result: dict = {"benchmark": "train_throughput", "quick": args.quick, "environment": env,
                    "settings": dataclasses.asdict(s)}
    start = time.perf_counter()

    print(f"\n== train step, {s.network or 'the recipe network (cbam-aspp-squeezenet, class head, conv10 of 32)'}, "
          "Adam, grasp_loss (grasp_weight 40), train mode ==")
    result["train_step"] = rows = train_section(s, child_args)
    print(table([{"size": r["size"], "batch": r["batch"], "impl": k, **v, "img_s": r["images_per_s"][k],
                  "ratio": r["ratio_jax_over_best_torch"] if k == "jax" else None,
                  "best": r["ratio_best_jax_over_best_torch"] if k == r["best_jax"] else None,
                  "compile_s": r["compile_s"] if k == "jax" else None,
                  "rss": r["peak_rss_gib"] if k == "jax" else None}
                 for r in rows for k, v in r.get("stats", {}).items()],
                [("size", "size", "d"), ("B", "batch", "d"), ("impl", "impl", ""), ("median ms", "median_ms", ".1f"),
                 ("q1", "q1_ms", ".1f"), ("q3", "q3_ms", ".1f"), ("min", "min_ms", ".1f"), ("max", "max_ms", ".1f"),
                 ("img/s", "img_s", ".1f"), ("jax/best torch (time)", "ratio", ".2f"),
                 ("best jax/best torch", "best", ".2f"),
                 ("compile s", "compile_s", ".1f"), ("peak GiB (row)", "rss", ".1f")]))
    for r in rows:
        if "error" in r:
            print(f"size {r['size']}, batch {r['batch']}: not measured, {r['error']}")
    if not args.skip_pipeline:
        print(f"\n== grain pipeline, training augmentation, batch {s.pipeline_batch} ==")
        result["pipeline"] = prow = pipeline_section(s)
        print(table(prow, [("input", "input_size", "d"), ("workers", "workers", "d"),
                           ("img/s", "images_per_s", ".1f"), ("first batch s", "first_batch_s", ".2f"),
                           ("data set", "dataset", "")]))
        jax_ips = {(r["size"], r["batch"]): r["images_per_s"]["jax"] for r in rows if "error" not in r}
        for p in prow:
            steps = [v for (size, _), v in jax_ips.items() if size == p["input_size"]]
            if steps:
                p["jax_step_images_per_s_best"] = max(steps)
                p["bound"] = "data" if p["images_per_s"] < max(steps) else "compute"
        verdicts = [f"{p['input_size']}px/{p['workers']}w: {p['bound']}" for p in prow if "bound" in p]
        if verdicts:
            print("bound (pipeline vs the JAX step's best img/s at that size): " + ", ".join(verdicts))
    return finish(result, "train_throughput", args.out, start)


if __name__ == "__main__":
    main()
