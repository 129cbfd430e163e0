"""The first figures on a GPU, in one time-bounded command: `benchmarks/gpu.sh` (or `python benchmarks/gpu.py`).

For the recipe's network (TrainConfig's defaults: cbam-aspp-squeezenet, class head, conv10 of 32; random
weights, the same in both libraries) in JAX on its default device and in the torch mirror (CUDA when torch
sees one, else the CPU), prints and writes to JSON:

- the device, the versions (jax, jaxlib, flax, torch, CUDA/cuDNN where there are);
- forward latency at batch 1 and batch 32 (`--size`, default 224): JAX the jit forward with BatchNorms folded
  (what `GraspDetector` runs), torch the mirror in eval mode under `inference_mode`, NCHW and channels_last;
- the train step at `--size` batch 32 (`--train-batch`): JAX `make_train_step` as `fit` builds it on one
  device (Adam, grasp_loss with grasp_weight 40), torch the mirror with the same loss terms; images/s;
- the JAX compile times (forward and train step).

Each measurement repeats for `--seconds` (default 10) or `--repeats`, whichever ends first, after warm-up, so
that the whole run stays under `--budget` seconds (default 270; `gpu.sh` also kills it at 300 s). The time
left is checked before each section, and a section that does not fit is reported as skipped, so a slow
machine still prints what it measured. `--quick`: 64 px, batches 1 and 2, two repeats (the CPU smoke test).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import environment, finish, print_environment, stats_ms, table  # noqa: E402

from jaxgrasp import runtime  # noqa: E402  (imports neither JAX nor torch)


@dataclasses.dataclass(frozen=True)
class Settings:
    size: int = 224
    forward_batches: tuple[int, ...] = (1, 32)
    train_batch: int = 32
    repeats: int = 50
    seconds: float = 10.0
    warmup: int = 3
    network: str | None = None  # the recipe's


QUICK = Settings(size=64, forward_batches=(1, 2), train_batch=2, repeats=2, seconds=2.0, warmup=1,
                 network="squeezenet")


def timed(fn, s: Settings, sync=lambda: None) -> dict:
    """Median etc. of `fn` after `s.warmup` calls, for `s.repeats` calls or `s.seconds`, whichever ends first."""
    for _ in range(s.warmup):
        fn()
    sync()
    seconds, start = [], time.perf_counter()
    while len(seconds) < s.repeats and (time.perf_counter() - start < s.seconds or len(seconds) < 2):
        t = time.perf_counter()
        fn()
        sync()
        seconds.append(time.perf_counter() - t)
    return stats_ms(seconds)


def versions() -> dict:
    import torch

    out = {"torch_cuda": torch.version.cuda, "torch_device": "cuda" if torch.cuda.is_available() else "cpu"}
    if torch.cuda.is_available():
        out["torch_gpu"] = torch.cuda.get_device_name(0)
        out["cudnn"] = torch.backends.cudnn.version()
    return out


def forward_rows(s: Settings, model, variables, device: str) -> list[dict]:
    import jax
    import numpy as np
    import torch
    from _train import synthetic_batch, torch_inputs, torch_net

    from jaxgrasp import models

    folded_model, folded = models.fold_batchnorm(model, variables)
    folded = jax.device_put(folded)
    forward = jax.jit(lambda v, x: folded_model.apply(v, x, train=False))
    nets = {layout: torch_net(model, variables, layout).to(device).eval() for layout in ("nchw", "channels_last")}
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    rows = []
    for batch in s.forward_batches:
        data = synthetic_batch(batch, s.size)
        x = jax.device_put(data["image"])
        start = time.perf_counter()
        compiled = forward.lower(folded, x).compile()
        compile_s = time.perf_counter() - start
        stats = {"jax-folded": timed(lambda compiled=compiled, x=x: jax.block_until_ready(compiled(folded, x)), s)}
        for layout, net in nets.items():
            xt = torch_inputs(data, layout, device)[0]

            def run(net=net, xt=xt):
                with torch.inference_mode():
                    net(xt)
            stats[f"torch-{layout}"] = timed(run, s, sync)
        rows.append({"what": "forward", "batch": batch, "compile_s": compile_s, "stats": stats,
                     "checksum": float(np.asarray(compiled(folded, x)["quality"]).mean())})
    return rows


def train_row(s: Settings, model, loss, grasp_weight, variables, device: str) -> dict:
    import torch
    from _train import jax_step, synthetic_batch, torch_net, torch_step

    from jaxgrasp.training.state import make_mesh

    data = synthetic_batch(s.train_batch, s.size)
    run, compile_s, _ = jax_step(model, loss, data, make_mesh(1), variables)
    sync = torch.cuda.synchronize if device == "cuda" else None
    stats = {"jax": timed(run, s)}
    for layout in ("nchw", "channels_last"):
        net = torch_net(model, variables, layout).to(device)
        stats[f"torch-{layout}"] = timed(torch_step(net, data, grasp_weight, layout, device, sync), s)
    return {"what": "train", "batch": s.train_batch, "compile_s": compile_s, "stats": stats}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="64 px, batches 1 and 2, 2 repeats: a smoke run")
    parser.add_argument("--size", type=int, default=None, help="input side in pixels (default 224)")
    parser.add_argument("--train-batch", type=int, default=None, help="train-step batch (default 32)")
    parser.add_argument("--seconds", type=float, default=None, help="timing per measurement, at most (default 10)")
    parser.add_argument("--budget", type=float, default=270.0, help="seconds for the whole run (default 270)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the cores)")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/gpu[-quick].json)")
    args = parser.parse_args(argv)
    begin = time.perf_counter()
    runtime.tune_glibc_malloc()  # before JAX and torch allocate (as the other benchmarks); no host devices
    import jax
    import torch
    from _train import recipe_model

    from jaxgrasp import models

    torch.set_num_threads(args.threads or runtime.cpu_count())
    s = QUICK if args.quick else Settings()
    s = dataclasses.replace(s, **{k: v for k, v in (("size", args.size), ("train_batch", args.train_batch),
                                                    ("seconds", args.seconds)) if v is not None})
    env = {**environment(runtime.allocator_description()), **versions(), "jax_backend": jax.default_backend()}
    print_environment(env)
    print(f"JAX backend {env['jax_backend']}; torch on {env['torch_device']}"
          + (f" ({env['torch_gpu']}, CUDA {env['torch_cuda']}, cuDNN {env['cudnn']})" if "torch_gpu" in env else ""))
    model, loss, grasp_weight = recipe_model(s.network)
    variables = jax.device_get(models.random_variables(model, 0))
    result = {"benchmark": "gpu", "quick": args.quick, "environment": env, "settings": dataclasses.asdict(s),
              "rows": [], "skipped": []}
    device = env["torch_device"]
    sections = [("forward", lambda: forward_rows(s, model, variables, device)),
                ("train", lambda: [train_row(s, model, loss, grasp_weight, variables, device)])]
    for name, section in sections:
        left = args.budget - (time.perf_counter() - begin)
        need = 2 * s.seconds * 3 * (len(s.forward_batches) if name == "forward" else 1)
        if left < need:
            result["skipped"].append(f"{name}: {left:.0f} s left of the budget, about {need:.0f} s needed")
            continue
        result["rows"] += section()
    rows = [{"what": r["what"], "batch": r["batch"], "impl": k, **v, "img_s": r["batch"] / v["median_ms"] * 1e3,
             "compile_s": r["compile_s"] if k.startswith("jax") else None}
            for r in result["rows"] for k, v in r["stats"].items()]
    print(f"\n== {s.network or 'the recipe network'} at {s.size} px ==")
    print(table(rows, [("what", "what", ""), ("B", "batch", "d"), ("impl", "impl", ""),
                       ("median ms", "median_ms", ".2f"), ("q1", "q1_ms", ".2f"), ("q3", "q3_ms", ".2f"),
                       ("img/s", "img_s", ".1f"), ("compile s", "compile_s", ".1f"), ("n", "repeats", "d")]))
    for line in result["skipped"]:
        print("skipped " + line)
    return finish(result, "gpu", args.out, begin)


if __name__ == "__main__":
    main()
