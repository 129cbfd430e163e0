"""Where the train step's time goes: XLA's per-op profile of the recipe's train step, on 1 and 2 host devices.

    python benchmarks/profile_step.py                      # 128 px, batch 8, 1 and 2 devices, 5 traced steps
    python benchmarks/profile_step.py --size 300 --devices 1
    python benchmarks/profile_step.py --quick              # squeezenet at 48 px: a smoke run

Runs `jax.profiler.trace` (perfetto JSON, no extra package) around a few steps of `_train.jax_step` (the
step `fit` runs) and sums the durations of the events XLA's CPU runtime records per HLO instruction (each
thunk: a convolution, a fusion, an all-reduce, a copy). Each instruction is named by the `op_name` its HLO
metadata carries (the flax module path and the JAX primitive; `transpose(...)` marks the backward pass) and
counted in one group: convolutions forward / backward, BatchNorm (statistics, normalisation and their
gradients), CBAM, ASPP, the cross-device all-reduces, the optimiser, the loss, the rest. Printed: ms per step
per group and its share, and the top instructions. Times are summed over the devices (threads) that ran them:
with 2 devices the total is twice the step time when both are busy. Writes benchmarks/results/profile_step.json.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import pathlib
import re
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(1, str(REPO))
from _common import RESULTS, table, write_json  # noqa: E402

from jaxgrasp import runtime  # noqa: E402

GROUPS = (  # (group, test on the op_name), first match wins
    ("all-reduce", lambda op, opcode: opcode in ("all-reduce", "all-reduce-start", "all-reduce-done", "all-gather")),
    ("optimiser", lambda op, opcode: "adam" in op or "apply_updates" in op or "scale_by" in op),
    ("batchnorm", lambda op, opcode: "bn/" in op or "batchnorm" in op.lower() or "/norm" in op),
    ("cbam", lambda op, opcode: "cbam" in op),
    ("aspp", lambda op, opcode: "aspp" in op),
    ("conv backward", lambda op, opcode: opcode == "convolution" and "transpose(" in op),
    ("conv forward", lambda op, opcode: opcode == "convolution"),
    ("loss", lambda op, opcode: "grasp_loss" in op or "loss" in op),
)
_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*\S+(?:\[[^\]]*\])?(?:\{[^}]*\})?\s+([\w\-]+)\(")
_CALLS = re.compile(r"calls=%?([\w.\-]+)")
_OP_NAME = re.compile(r'op_name="([^"]*)"')
_HEADER = re.compile(r"^%?([\w.\-]+)\s.*\{\s*$")


def hlo_ops(text: str) -> dict[str, tuple[str, str]]:
    """{instruction name: (opcode, op_name)} of an HLO module's text; a fusion takes the op_name of its
    fused computation's root (or of the first instruction there that has one) and the opcode of a
    convolution inside it, if any."""
    ops, computations, current = {}, {}, None
    for line in text.splitlines():
        header = _HEADER.match(line)
        if header and "=" not in line.split("{")[0]:
            current = header.group(1)
            computations[current] = {"op": "", "conv": False}
            continue
        m = _INSTRUCTION.match(line)
        if not m:
            continue
        name, opcode = m.groups()
        op = (_OP_NAME.search(line) or [None, ""])[1]
        calls = _CALLS.search(line)
        ops[name] = (opcode, op, calls.group(1) if calls else None)
        if current is not None:
            info = computations[current]
            if op and (not info["op"] or line.lstrip().startswith("ROOT")):
                info["op"] = op
            info["conv"] = info["conv"] or opcode == "convolution"
    out = {}
    for name, (opcode, op, calls) in ops.items():
        if calls in computations:
            inner = computations[calls]
            op = op or inner["op"]
            opcode = "convolution" if inner["conv"] else opcode
        out[name] = (opcode, op)
    return out


def group_of(opcode: str, op: str) -> str:
    return next((g for g, test in GROUPS if test(op, opcode)), "other")


def profile(model, loss, data, devices: int, steps: int, variables) -> dict:
    import jax
    from _train import jax_step

    from jaxgrasp.training.state import make_mesh

    run, compile_s, compiled = jax_step(model, loss, data, make_mesh(devices), variables)
    ops = hlo_ops(compiled.as_text())
    for _ in range(2):
        run()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        with jax.profiler.trace(tmp, create_perfetto_trace=True):
            for _ in range(steps):
                run()
        wall = (time.perf_counter() - start) / steps
        path = sorted(pathlib.Path(tmp).rglob("*.trace.json.gz"))[-1]
        trace = json.load(gzip.open(path))
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    per_op = collections.Counter()
    for e in events:
        if e.get("ph") == "X" and e.get("name") in ops:
            per_op[e["name"]] += e.get("dur", 0.0) / 1e3 / steps  # ms per step
    groups = collections.Counter()
    for name, ms in per_op.items():
        groups[group_of(*ops[name])] += ms
    total = sum(per_op.values())
    return {"devices": devices, "step_ms_traced": wall * 1e3, "compile_s": compile_s, "op_ms_per_step": total,
            "groups": {g: {"ms": ms, "share": ms / total} for g, ms in groups.most_common()},
            "top": [{"name": n, "ms": ms, "share": ms / total, "opcode": ops[n][0], "op_name": ops[n][1][-110:]}
                    for n, ms in per_op.most_common(40)]}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="squeezenet at 48 px batch 2, 2 steps")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2], help="mesh sizes to profile (default 1 2)")
    parser.add_argument("--steps", type=int, default=5, help="traced steps (default 5)")
    parser.add_argument("--top", type=int, default=12, help="instructions listed (default 12)")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    runtime.configure_cpu(host_devices=max(args.devices))
    import jax
    from _train import recipe_model, synthetic_batch

    from jaxgrasp import models

    size, batch, steps = (48, 2, 2) if args.quick else (args.size, args.batch, args.steps)
    model, loss, _ = recipe_model("squeezenet" if args.quick else None)
    variables = jax.device_get(models.random_variables(model, 0))
    data = synthetic_batch(batch, size)
    result = {"benchmark": "profile_step", "size": size, "batch": batch, "runs": []}
    for n in [d for d in args.devices if d <= len(jax.devices()) and batch % d == 0]:
        r = profile(model, loss, data, n, steps, variables)
        result["runs"].append(r)
        print(f"\n== {size} px, batch {batch}, {n} device(s): {r['step_ms_traced']:.1f} ms per traced step, "
              f"{r['op_ms_per_step']:.1f} ms of ops per step (summed over devices) ==")
        print(table([{"group": g, **v, "share": 100 * v["share"]} for g, v in r["groups"].items()],
                    [("group", "group", ""), ("ms/step", "ms", ".1f"), ("%", "share", ".1f")]))
        print(table([{**t, "share": 100 * t["share"]} for t in r["top"][:args.top]],
                    [("instruction", "name", ""), ("opcode", "opcode", ""), ("ms/step", "ms", ".2f"),
                     ("%", "share", ".1f"), ("op_name", "op_name", "")]))
    out = args.out or RESULTS / ("profile_step-quick.json" if args.quick else "profile_step.json")
    print(f"\nwrote {write_json(result, out)}")
    return result


if __name__ == "__main__":
    main()
