"""Parameter counts: unique (what the optimiser sees) and per call (what torchsummary prints).

torchsummary hooks every module and adds its parameters once per *call*, so CBAM's shared MLP, applied to
the average- and the max-pooled features, is counted twice. That is how the paper's Table 1 gets 226,332
for CBAM-SqueezeNet. ``param_table`` counts real calls: it runs the model abstractly (``jax.eval_shape``)
under ``flax.linen.intercept_methods`` and records every ``__call__`` of every submodule; a parameter leaf
then counts once per call of the module that owns it. Batch statistics are not parameters (as in torch).

Figures (1 input channel, regression head):

    ==========================  =========  ==========
    network                     unique     per call
    ==========================  =========  ==========
    squeezenet                  209,176    209,176
    cbam-squeezenet             217,852    226,332     (CBAMs: 386 + 8,290 unique; MLPs 288 + 8,192 counted twice)
    cbam-aspp-squeezenet        218,444    226,924     (ASPP on conv10, 4 -> 4, width 4: 592)
      aspp_placement='fire9'    276,464    284,944     (ASPP 256 -> 4, width 8: 59,640, replaces conv10's 1,028)
    ==========================  =========  ==========
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from typing import Any, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from jaxgrasp.paths import flatten


def count_params(params: Any) -> int:
    """Number of scalars in a parameter tree (as flax's examples/imagenet counts them)."""
    return int(sum(np.prod(np.shape(x)) for x in jax.tree_util.tree_leaves(params)))


@dataclasses.dataclass(frozen=True)
class ParamRow:
    module: str
    unique: int
    per_call: int


@dataclasses.dataclass(frozen=True)
class ParamTable:
    """Per top-level module: unique parameters and parameters counted once per call (torchsummary)."""

    rows: tuple[ParamRow, ...]

    @property
    def unique_total(self) -> int:
        return sum(r.unique for r in self.rows)

    @property
    def per_call_total(self) -> int:
        return sum(r.per_call for r in self.rows)

    def row(self, module: str) -> ParamRow:
        for r in self.rows:
            if r.module == module:
                return r
        raise KeyError(f"no top-level module {module!r}; modules are {[r.module for r in self.rows]}")

    def text(self) -> str:
        """A fixed-width table with totals, for notes, logs and notebooks."""
        width = max([len("module"), len("total")] + [len(r.module) for r in self.rows])
        line = f"{'-' * width}  {'-' * 9}  {'-' * 9}"
        out = [f"{'module':<{width}}  {'unique':>9}  {'per call':>9}", line]
        out += [f"{r.module:<{width}}  {r.unique:>9,}  {r.per_call:>9,}" for r in self.rows]
        out += [line, f"{'total':<{width}}  {self.unique_total:>9,}  {self.per_call_total:>9,}"]
        return "\n".join(out)

    __str__ = text


def module_calls(model: nn.Module, variables: Mapping[str, Any], input_size: tuple[int, int] = (32, 32)) -> Counter:
    """How many times each submodule path (tuple of names) is called in one eval forward pass, in first-call
    order."""
    calls: Counter = Counter()

    def interceptor(next_fun, args, kwargs, context):
        if context.method_name == "__call__":
            calls[tuple(context.module.path)] += 1
        return next_fun(*args, **kwargs)

    x = jax.ShapeDtypeStruct((1, *input_size, model.in_channels), jnp.float32)
    with nn.intercept_methods(interceptor):
        jax.eval_shape(lambda v, inp: model.apply(v, inp, train=False), dict(variables), x)
    return calls


def param_table(model: nn.Module, variables: Mapping[str, Any], input_size: tuple[int, int] = (32, 32)) -> ParamTable:
    """Unique and per-call parameter counts of ``model`` per top-level module, in parameter-tree order."""
    calls = module_calls(model, variables, input_size)
    unique: dict[str, int] = {}
    per_call: dict[str, int] = {}
    for path, leaf in flatten(variables["params"]).items():
        names = tuple(path.split("/"))
        owner = names[:-1]
        if calls[owner] == 0:
            raise RuntimeError(f"parameter {'/'.join(names)} belongs to a module the forward pass never calls")
        size = int(np.prod(np.shape(leaf)))
        unique[names[0]] = unique.get(names[0], 0) + size
        per_call[names[0]] = per_call.get(names[0], 0) + size * calls[owner]
    # Counter keeps first-call order, so rows follow the forward pass (the parameter dict is sorted by name).
    order = [p[0] for p in calls if len(p) == 1 and p[0] in unique]
    order += sorted(set(unique) - set(order))
    return ParamTable(tuple(ParamRow(m, unique[m], per_call[m]) for m in order))
