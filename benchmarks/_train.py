"""The train steps the benchmarks time: the recipe's network (TrainConfig's defaults: cbam-aspp-squeezenet,
class head, conv10 of 32, `grasp_loss` with grasp_weight 40) in JAX as `jaxgrasp.training.loop.fit` builds
it, and the torch mirror with the same weights and the same loss terms (`torch_grasp_loss`).

Imported lazily by `train_throughput.py` and `gpu.py` (it imports JAX and torch).
"""

from __future__ import annotations

import time

import numpy as np

LR = 1e-3


def recipe_model(network: str | None = None):
    """The network `python -m train.pretrain` trains by default (or `network` with the recipe's head)."""
    from jaxgrasp.training.config import TrainConfig
    from jaxgrasp.training.loop import build_model

    config = TrainConfig()
    if network is not None:
        import dataclasses

        config = dataclasses.replace(config, network=network)
    return build_model(config), config.loss_fn(), config.grasp_weight


def synthetic_batch(batch: int, size: int, seed: int = 0) -> dict:
    """A training batch of the step's keys: a smooth depth-like image and the target maps of one grasp each."""
    from scipy import ndimage

    from jaxgrasp.grasp import MAP_KEYS, Grasp, render_grasp_maps

    rng = np.random.default_rng(seed)
    image = np.clip(ndimage.gaussian_filter(rng.normal(size=(batch, size, size, 1)), (0, 3, 3, 0)) * 3, -1, 1)
    maps = []
    for _ in range(batch):
        g = Grasp(rng.uniform(0.3, 0.7) * size, rng.uniform(0.3, 0.7) * size, rng.uniform(-1.5, 1.5),
                  size * 0.2, size * 0.1)
        maps.append(render_grasp_maps(g.to_rectangle()[None], (size, size)))
    out = {"image": image.astype(np.float32)}
    out.update({k: np.stack([m[k] for m in maps]) for k in MAP_KEYS})
    return out


def jax_step(model, loss, data: dict, mesh, variables) -> tuple:
    """(blocking one-step call, compile seconds, the compiled step): `make_train_step` on `mesh` with Adam,
    the state from `create_state` (its own copy of `variables`: the step donates its buffers). `data` is this
    process's rows of the batch."""
    import jax
    import optax

    from jaxgrasp.training.state import create_state
    from jaxgrasp.training.step import make_train_step, put_batch, put_replicated

    tx = optax.adam(LR)
    box = {"state": put_replicated(create_state(jax.tree.map(np.array, variables), tx, seed=0), mesh)}
    on_device = put_batch(data, mesh)
    start = time.perf_counter()
    compiled = make_train_step(model, tx, mesh, loss=loss).lower(box["state"], on_device).compile()
    compile_s = time.perf_counter() - start

    def run():
        box["state"], metrics = compiled(box["state"], on_device)
        float(metrics["loss"])  # blocks, as the training loop's per-step loss read does
    return run, compile_s, compiled


def torch_grasp_loss(outs, targets: dict, grasp_weight: float):
    """`jaxgrasp.models.losses.grasp_loss` (kind mse) for the mirror's NCHW outputs: quality MSE, angle
    (weighted cross-entropy of the class head, or weighted MSE of cos and sin), weighted width MSE."""
    import torch
    import torch.nn.functional as F

    quality = targets["quality"]
    weights = torch.where(quality > 0, grasp_weight, 1.0) if grasp_weight != 1.0 else torch.ones_like(quality)

    def weighted(err, w):
        return (err * w).sum() / w.sum().clamp_min(1e-12)

    total = F.mse_loss(outs[0], quality)
    if len(outs) == 3:  # class head: (pos, angle_logits, width)
        classes = targets["angle_class"][:, 0].long()
        ce = F.cross_entropy(outs[1], classes, reduction="none")
        total = total + weighted(ce, torch.where(classes == 0, 1.0, grasp_weight))
        total = total + weighted((outs[2] - targets["width"]) ** 2, weights)
    else:  # regression head: (pos, cos, sin, width)
        for o, key in zip(outs[1:], ("cos", "sin", "width")):
            total = total + weighted((o - targets[key]) ** 2, weights)
    return total


def torch_net(model, variables, layout: str = "nchw"):
    """The torch mirror of `model` with `variables`, in train mode, NCHW or channels_last."""
    import torch

    from jaxgrasp.torch.convert import jax_to_torch
    from jaxgrasp.torch.networks import mirror

    net = mirror(model)
    net.load_state_dict(jax_to_torch(variables, model))
    if layout == "channels_last":
        net = net.to(memory_format=torch.channels_last)
    return net.train()


def torch_inputs(data: dict, layout: str = "nchw", device: str = "cpu") -> tuple:
    import torch

    x = torch.from_numpy(np.ascontiguousarray(data["image"].transpose(0, 3, 1, 2))).to(device)
    if layout == "channels_last":
        x = x.contiguous(memory_format=torch.channels_last)
    targets = {k: torch.from_numpy(np.ascontiguousarray(data[k][:, None])).to(device)
               for k in ("quality", "cos", "sin", "width", "angle_class")}
    return x, targets


def torch_step(net, data: dict, grasp_weight: float, layout: str = "nchw", device: str = "cpu", sync=None,
               bfloat16: bool = False):
    """A blocking one-step call of `net` (train mode; e.g. `torch_net`, or DDP around it) with Adam and
    `torch_grasp_loss`. `bfloat16`: the forward under torch's autocast (bfloat16 convolutions, float32
    weights and optimiser), torch's mixed precision on a CPU with bfloat16 arithmetic."""
    import contextlib

    import torch

    x, targets = torch_inputs(data, layout, device)
    opt = torch.optim.Adam(net.parameters(), lr=LR)
    precision = (lambda: torch.autocast(device, dtype=torch.bfloat16)) if bfloat16 else contextlib.nullcontext

    def run():
        opt.zero_grad(set_to_none=True)
        with precision():
            outputs = net(x)
        loss = torch_grasp_loss([o.float() for o in outputs], targets, grasp_weight)
        loss.backward()
        opt.step()
        loss.item()
        if sync is not None:
            sync()
    return run
