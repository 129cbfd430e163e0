"""The network's own versions of two layers against flax's and XLA's: does each still pay on this machine?

    python benchmarks/layer_choices.py               # 128 px train step, batch 8, 1 and 2 host devices;
                                                     # batch-1 forward at 224 and 300 px
    python benchmarks/layer_choices.py --size 300
    python benchmarks/layer_choices.py --quick       # 48 px, batch 2, 1 device, 2 repeats, each choice in one
                                                     # place (pooling: squeezenet's train step; spatial conv: the
                                                     # forward): a smoke run

- max pooling: `jaxgrasp.models.layers.max_pool_2x2`, a max over a reshape, against flax's `nn.max_pool`
  (XLA's CPU backend differentiates a reduce_window max through four index arrays per pooling);
- CBAM's 7x7 spatial conv (2 channels -> 1): `layers.few_channel_conv`, shifted planes with a custom gradient,
  against XLA's convolution (slow for so few channels, above all in a batch-1 forward).

Each is the recipe's network (`_train.recipe_model`) built as it is and with one layer swapped back, timed
interleaved in one process: the train step on each mesh, and the inference forward (batch 1). The
parameters are the same either way. Writes benchmarks/results/layer_choices[-quick].json.
"""

from __future__ import annotations

import argparse
import contextlib
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import environment, finish, interleaved, print_environment, stats_ms, table  # noqa: E402

from jaxgrasp import runtime  # noqa: E402

CHOICES = {"pooling": "nn.max_pool", "spatial conv": "XLA conv"}
# --quick times each choice where it mattered most when measured, so that the smoke run compiles 4 networks, not 6
QUICK_PLACES = {"pooling": "train", "spatial conv": "forward"}
# --quick trains squeezenet: the recipe's pooling without CBAM and ASPP, whose train steps compile in 6 s, not 18
QUICK_TRAIN_NETWORK = "squeezenet"


def reduce_window_pool(x):
    import flax.linen as nn

    return nn.max_pool(x, (2, 2), strides=(2, 2), padding="VALID")


@contextlib.contextmanager
def swapped(choice: str | None):
    """The network with `choice` ('pooling', 'spatial conv') swapped back to flax's / XLA's; None: as it is.
    The modules call these names at trace time, so each swap holds while a function is traced."""
    from jaxgrasp.models import layers, squeezenet

    pool, spatial = squeezenet.max_pool_2x2, layers.few_channel_conv
    try:
        if choice == "pooling":
            squeezenet.max_pool_2x2 = reduce_window_pool
        elif choice == "spatial conv":
            layers.few_channel_conv = layers._xla_conv
        yield
    finally:
        squeezenet.max_pool_2x2, layers.few_channel_conv = pool, spatial


def _versions(choice: str) -> dict:
    return {"the network's": None, CHOICES[choice]: choice}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help="48 px, batch 2, 1 device, 2 repeats; pooling in squeezenet's train step, spatial "
                             "conv in the forward")
    parser.add_argument("--size", type=int, default=128, help="train step input size (default 128)")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--forward-sizes", type=int, nargs="*", default=[224, 300], help="batch-1 forward sizes")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    runtime.configure_cpu()
    import jax
    import numpy as np
    from _train import jax_step, recipe_model, synthetic_batch

    from jaxgrasp import models
    from jaxgrasp.training.state import make_mesh

    quick = args.quick
    size, batch, repeats = (48, 2, 2) if quick else (args.size, args.batch, args.repeats)
    train_network = QUICK_TRAIN_NETWORK if quick else None  # None: the recipe's
    forward_sizes = [48] if quick else args.forward_sizes
    env = environment(runtime.allocator_description())
    print_environment(env)
    start = time.perf_counter()
    result = {"benchmark": "layer_choices", "quick": quick, "environment": env, "size": size, "batch": batch,
              "rows": []}

    def report(row: dict) -> None:
        st = row["stats"]
        ours, theirs = (v["median_ms"] for v in st.values())
        row["speedup"] = theirs / ours
        result["rows"].append(row)
        print(f"\n== {row['choice']}: {row['what']} ==")
        print(table([{"version": k, **v} for k, v in st.items()],
                    [("version", "version", ""), ("median ms", "median_ms", ".1f"), ("q1", "q1_ms", ".1f"),
                     ("q3", "q3_ms", ".1f")]))
        print(f"{list(st)[1]} / the network's: {theirs / ours:.2f}x")

    data = synthetic_batch(batch, size)
    own: dict = {}  # the network's own versions, compiled once and timed against each replaced layer

    def compiled(key, swap, make):
        if swap is None and key in own:
            return own[key]
        with swapped(swap):
            fn = make()  # traced and run once while the swap holds
        if swap is None:
            own[key] = fn
        return fn

    def train_fn(devices):
        model, loss, _ = recipe_model(train_network)
        run, _, _ = jax_step(model, loss, data, make_mesh(devices), models.random_variables(model, 0))
        run()
        return run

    def forward_fn(x):
        model, _, _ = recipe_model()
        variables = models.random_variables(model, 0)
        forward = jax.jit(lambda v, x, model=model: model.apply(v, x, train=False))
        jax.block_until_ready(forward(variables, x))
        return lambda f=forward, v=variables, x=x: jax.block_until_ready(f(v, x))

    meshes = [n for n in ((1,) if quick else (1, 2)) if n <= len(jax.devices()) and batch % n == 0]
    for choice in CHOICES:
        places = {QUICK_PLACES[choice]} if quick else {"train", "forward"}
        for devices in meshes if "train" in places else []:
            fns = {name: compiled(("train", devices), swap, lambda d=devices: train_fn(d))
                   for name, swap in _versions(choice).items()}
            st = {k: stats_ms(v) for k, v in interleaved(fns, repeats).items()}
            report({"choice": choice, "what": f"train step, {size} px, batch {batch}, {devices} device(s)"
                    + (f", {train_network}" if train_network else ""), "devices": devices, "stats": st})
        for fsize in forward_sizes if "forward" in places else []:
            x = np.asarray(synthetic_batch(1, fsize)["image"])
            fns = {name: compiled(("forward", fsize), swap, lambda x=x: forward_fn(x))
                   for name, swap in _versions(choice).items()}
            st = {k: stats_ms(v) for k, v in interleaved(fns, repeats).items()}
            report({"choice": choice, "what": f"forward, {fsize} px, batch 1", "devices": 1, "stats": st})
    return finish(result, "layer_choices", args.out, start)


if __name__ == "__main__":
    main()
