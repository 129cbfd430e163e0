"""The max pooling's share of the train step: the network's pooling against flax's `nn.max_pool`.

    python benchmarks/pooling.py                 # 128 px, batch 8, 1 and 2 host devices
    python benchmarks/pooling.py --size 300
    python benchmarks/pooling.py --quick         # squeezenet at 48 px, batch 2, 1 device: a smoke run

`jaxgrasp.models.layers.max_pool_2x2` is a max over a reshape because XLA's CPU backend differentiates a
reduce_window max (`nn.max_pool`) through four index arrays per pooling (benchmarks/README.md, "The train
step, 2026-12-17"). This script keeps that choice checkable on any machine: the recipe's train step
(`_train.jax_step`) built twice, once as it is and once with `nn.max_pool` patched in, timed interleaved in one
process on each mesh. Writes benchmarks/results/pooling.json.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import environment, finish, interleaved, print_environment, stats_ms, table  # noqa: E402

from jaxgrasp import runtime  # noqa: E402


def reduce_window_pool(x):
    import flax.linen as nn

    return nn.max_pool(x, (2, 2), strides=(2, 2), padding="VALID")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="squeezenet at 48 px, batch 2, 1 device, 2 repeats")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    runtime.configure_cpu()
    import jax
    from _train import jax_step, recipe_model, synthetic_batch

    from jaxgrasp import models
    from jaxgrasp.models import layers, squeezenet
    from jaxgrasp.training.state import make_mesh

    size, batch, repeats = (48, 2, 2) if args.quick else (args.size, args.batch, args.repeats)
    env = environment(runtime.allocator_description())
    print_environment(env)
    start = time.perf_counter()
    result = {"benchmark": "pooling", "quick": args.quick, "environment": env, "size": size, "batch": batch,
              "rows": []}
    data = synthetic_batch(batch, size)
    poolings = {"reshape (the network's)": layers.max_pool_2x2, "nn.max_pool": reduce_window_pool}
    for devices in [n for n in ((1,) if args.quick else (1, 2)) if n <= len(jax.devices()) and batch % n == 0]:
        fns = {}
        try:
            for name, pool in poolings.items():
                squeezenet.max_pool_2x2 = pool  # the model calls the name it imported at trace time
                model, loss, _ = recipe_model("squeezenet" if args.quick else None)
                fns[name] = jax_step(model, loss, data, make_mesh(devices), models.random_variables(model, 0))[0]
        finally:
            squeezenet.max_pool_2x2 = layers.max_pool_2x2
        st = {k: stats_ms(v) for k, v in interleaved(fns, repeats).items()}
        ours, theirs = (st[k]["median_ms"] for k in poolings)
        result["rows"].append({"devices": devices, "stats": st, "speedup": theirs / ours})
        print(f"\n== {size} px, batch {batch}, {devices} device(s) ==")
        print(table([{"pooling": k, **v} for k, v in st.items()],
                    [("pooling", "pooling", ""), ("median ms", "median_ms", ".1f"), ("q1", "q1_ms", ".1f"),
                     ("q3", "q3_ms", ".1f")]))
        print(f"nn.max_pool / reshape: {theirs / ours:.2f}x")
    return finish(result, "pooling", args.out, start)


if __name__ == "__main__":
    main()
