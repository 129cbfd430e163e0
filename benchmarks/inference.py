"""Inference benchmark: jaxgrasp's jit forward against the torch mirror, decoding, detection, scaling, malloc.

    python benchmarks/inference.py            # the full run (a few minutes on 2 cores)
    python benchmarks/inference.py --quick    # tiny sizes, 2 repeats: a smoke run of every section

Measures, on random weights (speed does not depend on them; the same weights in both libraries):

- forward latency of squeezenet, cbam-squeezenet, cbam-aspp-squeezenet at 300x300 depth, batch 1 and 8:
  JAX (jit, eval mode; also with its BatchNorms folded into the convolutions, `jax-folded`, which is what
  `GraspDetector` runs; and, for a batch that splits over the host devices `configure_cpu` starts, with the
  batch split over them, `jax-mesh`) and the torch mirror (eval, inference_mode) in NCHW and channels_last, in this one
  process, interleaved after warm-up; median, IQR, min/max, images/s, JAX / best torch; compile time;
  FLOPs per image from XLA's cost analysis and the achieved fraction of a measured float32 matmul rate;
- grasp decoding per image: the host reference (scipy) against `jaxgrasp.device_decode` (float64, float32);
- `GraspDetector.detect` on a 640x480 frame (when jaxgrasp.detect exists);
- latency against input size (224, 300, 448, 640x480) for cbam-aspp-squeezenet, batch 1;
- glibc malloc tuning: child processes with stock glibc, with MALLOC_MMAP_MAX_/MALLOC_TRIM_THRESHOLD_ in the
  environment, and with `jaxgrasp.runtime.tune_glibc_malloc` (mallopt) in-process;
- the runtimes a robot PC may run (`--runtimes`, also in the full run; benchmarks/_runtimes.py): the shipped
  models on JAX (folded), ONNX Runtime float32 and int8, the torch export NCHW and channels_last, each runtime
  in a child process of its own: network latency and GraspDetector.detect on a real 640x480 frame, and each
  runtime's top-1 on the real validation crops.

Both libraries share the process and so the allocator (printed); torch.set_num_threads(cores), XLA uses
its default pool of one thread per core. Writes JSON (default benchmarks/results/inference.json).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import RESULTS, environment, interleaved, print_environment, stats_ms, table, write_json  # noqa: E402

from jaxgrasp import runtime  # noqa: E402  (imports neither JAX nor torch)

NETWORKS = ("squeezenet", "cbam-squeezenet", "cbam-aspp-squeezenet")
RECIPE = "recipe"  # the network train.pretrain trains (TrainConfig's defaults); "recipe:NAME": NAME with its head
SCALING_NETWORK = "cbam-aspp-squeezenet"
TORCH_LAYOUTS = ("nchw", "channels_last")


@dataclasses.dataclass(frozen=True)
class Settings:
    size: int = 300
    batches: tuple[int, ...] = (1, 8)
    networks: tuple[str, ...] = NETWORKS
    repeats: int = 15
    scaling_sizes: tuple[tuple[int, int], ...] = ((224, 224), (300, 300), (448, 448), (480, 640))
    matmul_n: int = 2048
    decode_batch: int = 8
    decode_repeats: int = 10
    top_k: int = 5
    min_distance: int = 20
    frame: tuple[int, int] = (480, 640)
    detect_input_sizes: tuple[int, ...] = (300, 128)
    malloc_size: int = 300
    malloc_repeats: int = 15
    malloc_rounds: int = 2
    scaling_network: str = SCALING_NETWORK
    detector_network: str = RECIPE
    detector_sizes: tuple[int, ...] = (224, 300)
    warmup: int = 3


QUICK = Settings(size=64, batches=(1, 2), networks=("squeezenet",), repeats=2, scaling_sizes=((32, 32), (64, 64)),
                 matmul_n=256, decode_batch=2, decode_repeats=2, min_distance=5, frame=(120, 160),
                 detect_input_sizes=(64,), malloc_size=32, malloc_repeats=3, malloc_rounds=1,
                 scaling_network="squeezenet", detector_network="recipe:squeezenet", detector_sizes=(64,),
                 warmup=2)
MALLOC_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(runtime.TRIM_THRESHOLD)}


# ------------------------------------------------------------------------------------------ helpers
class Bench:
    """Networks, compiled forwards and torch mirrors, built once per (network, shape) and reused."""

    def __init__(self):
        import jax
        import numpy as np
        import torch

        from jaxgrasp import models

        self.jax, self.np, self.torch, self.models = jax, np, torch, models
        self._nets: dict = {}
        self._folded: dict = {}
        self._compiled: dict = {}

    def network(self, name: str):
        if name not in self._nets:
            import copy

            from jaxgrasp.torch.convert import jax_to_torch
            from jaxgrasp.torch.networks import mirror

            if name.startswith(RECIPE):
                from _train import recipe_model

                model = recipe_model(name.partition(":")[2] or None)[0]
            else:
                model = self.models.build(name)
            variables = self.jax.device_put(self.models.random_variables(model, 0))
            net = mirror(model)
            net.load_state_dict(jax_to_torch(variables, model))
            net.eval()
            net_cl = copy.deepcopy(net).to(memory_format=self.torch.channels_last).eval()
            self._nets[name] = (model, variables, {"nchw": net, "channels_last": net_cl})
            self._folded[name] = self.jax.device_put(self.models.fold_batchnorm(model, variables)[1])
        return self._nets[name]

    def variables(self, name: str, folded: bool = False):
        _, variables, _ = self.network(name)
        return self._folded[name] if folded else variables

    def forward(self, name: str, shape: tuple[int, int, int, int], folded: bool = False):
        """(compiled forward, compile seconds, XLA's FLOPs) of `name` for NHWC `shape`; `folded`: with its
        BatchNorms folded into the convolutions (`jaxgrasp.models.fold`, what GraspDetector runs)."""
        key = (name, shape, folded)
        if key not in self._compiled:
            model = self.network(name)[0].clone(fold_bn=folded)
            variables = self.variables(name, folded)
            fn = self.jax.jit(lambda v, x: model.apply(v, x, train=False))
            x = self.jax.ShapeDtypeStruct(shape, self.np.float32)
            start = time.perf_counter()
            compiled = fn.lower(variables, x).compile()
            seconds = time.perf_counter() - start
            cost = compiled.cost_analysis()
            cost = cost[0] if isinstance(cost, (list, tuple)) else cost
            self._compiled[key] = (compiled, seconds, float((cost or {}).get("flops", float("nan"))))
        return self._compiled[key]

    def inputs(self, shape, seed: int = 0):
        """A depth-like input (smooth, GG-CNN-normalised range) as a JAX array and NCHW / channels_last tensors."""
        from scipy import ndimage

        rng = self.np.random.default_rng(seed)
        x = ndimage.gaussian_filter(rng.normal(size=shape), (0, 3, 3, 0)).astype(self.np.float32) * 3
        x = self.np.clip(x, -1, 1)
        xt = self.torch.from_numpy(self.np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
        cl = xt.contiguous(memory_format=self.torch.channels_last)
        return x, self.jax.device_put(x), {"nchw": xt, "channels_last": cl}

    def mesh_forward(self, name: str, shape):
        """(compiled forward, its variables, its input, device count) with the batch split over the host
        devices (`make_mesh`, as `fit` splits a training batch), or None when it splits over one only."""
        from jaxgrasp.training.state import make_mesh
        from jaxgrasp.training.step import put_batch, put_replicated

        key = (name, shape, "mesh")
        if key not in self._compiled:
            mesh = make_mesh(batch_size=shape[0])
            self._compiled[key] = None
            if mesh.devices.size > 1:
                model, variables, _ = self.network(name)
                x = put_batch({"image": self.inputs(shape)[0]}, mesh, keys=("image",))["image"]
                v = put_replicated(variables, mesh)
                fn = self.jax.jit(lambda v, x: model.apply(v, x, train=False))
                self._compiled[key] = (fn.lower(v, x).compile(), v, x, int(mesh.devices.size))
        return self._compiled[key]

    def timers(self, name: str, shape):
        """Blocking zero-argument calls: 'jax', 'jax-folded' (BatchNorms folded), 'jax-mesh' (the batch split
        over the host devices, when it splits), 'torch-nchw', 'torch-channels_last'."""
        _, _, nets = self.network(name)
        _, xj, xt = self.inputs(shape)
        torch, jax = self.torch, self.jax
        meshed = self.mesh_forward(name, shape)

        def jax_run(folded):
            compiled, variables = self.forward(name, shape, folded)[0], self.variables(name, folded)

            def run():
                jax.block_until_ready(compiled(variables, xj))
            return run

        def torch_run(layout):
            def run():
                with torch.inference_mode():
                    nets[layout](xt[layout])
            return run

        fns = {"jax": jax_run(False), "jax-folded": jax_run(True)}
        if meshed is not None:
            compiled, v, x, _ = meshed
            fns["jax-mesh"] = lambda: jax.block_until_ready(compiled(v, x))
        return {**fns, **{f"torch-{layout}": torch_run(layout) for layout in TORCH_LAYOUTS}}

    def parity(self, name: str, shape, folded: bool = False) -> float:
        """Largest |JAX - torch| over the output maps for the same weights and input (a sanity check)."""
        compiled, _, _ = self.forward(name, shape, folded)
        _, _, nets = self.network(name)
        _, xj, xt = self.inputs(shape)
        out = self.jax.device_get(compiled(self.variables(name, folded), xj))
        with self.torch.inference_mode():
            outs = nets["nchw"](xt["nchw"])
        return max(float(self.np.abs(out[k] - t.numpy().transpose(0, 2, 3, 1)).max())
                   for k, t in zip(nets["nchw"].output_names, outs))


def matmul_flops(n: int, repeats: int = 5) -> dict:
    """The machine's float32 matmul rate: best of `repeats` jnp.dot of two n x n matrices."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    dot = jax.jit(jnp.dot)
    jax.block_until_ready(dot(a, b))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(dot(a, b))
        times.append(time.perf_counter() - start)
    best = min(times)
    return {"n": n, "best_s": best, "flops_per_s": 2.0 * n**3 / best}


# ------------------------------------------------------------------------------------------ sections
def forward_section(bench: Bench, s: Settings, peak: float) -> list[dict]:
    rows = []
    for name in s.networks:
        for batch in s.batches:
            shape = (batch, s.size, s.size, 1)
            _, compile_s, flops = bench.forward(name, shape)
            meshed = bench.mesh_forward(name, shape)
            times = interleaved(bench.timers(name, shape), s.repeats, s.warmup)
            st = {k: stats_ms(v) for k, v in times.items()}
            best_torch = min((k for k in st if k.startswith("torch")), key=lambda k: st[k]["median_ms"])
            jax_s = st["jax"]["median_ms"] / 1e3
            row = {"network": name, "batch": batch, "size": s.size, "compile_s": compile_s,
                   "flops_per_image": flops / batch, "stats": st,
                   "images_per_s": {k: batch / (v["median_ms"] / 1e3) for k, v in st.items()},
                   "best_torch": best_torch,
                   "ratio_jax_over_best_torch": st["jax"]["median_ms"] / st[best_torch]["median_ms"],
                   "ratio_jax_folded_over_best_torch": st["jax-folded"]["median_ms"] / st[best_torch]["median_ms"],
                   "jax_mesh_devices": meshed[3] if meshed else 1,
                   **({"ratio_jax_mesh_over_best_torch": st["jax-mesh"]["median_ms"] / st[best_torch]["median_ms"]}
                      if "jax-mesh" in st else {}),
                   "jax_flops_per_s": flops / jax_s, "jax_fraction_of_matmul": flops / jax_s / peak,
                   "max_abs_diff_jax_torch": bench.parity(name, shape),
                   "max_abs_diff_jax_folded_torch": bench.parity(name, shape, folded=True)}
            rows.append(row)
    return rows


def print_forward(rows: list[dict]) -> None:
    flat = []
    for r in rows:
        for impl, st in r["stats"].items():
            flat.append({"network": r["network"], "batch": r["batch"], "impl": impl, **st,
                         "img_s": r["images_per_s"][impl],
                         "ratio": r[f"ratio_{impl.replace('-', '_')}_over_best_torch"] if impl.startswith("jax")
                         else None,
                         "compile_s": r["compile_s"] if impl == "jax" else None,
                         "gflop_img": r["flops_per_image"] / 1e9 if impl == "jax" else None,
                         "frac": r["jax_fraction_of_matmul"] if impl == "jax" else None})
    print(table(flat, [("network", "network", ""), ("B", "batch", "d"), ("impl", "impl", ""),
                       ("median ms", "median_ms", ".2f"), ("q1", "q1_ms", ".2f"), ("q3", "q3_ms", ".2f"),
                       ("min", "min_ms", ".2f"), ("max", "max_ms", ".2f"), ("img/s", "img_s", ".1f"),
                       ("jax/best torch", "ratio", ".2f"), ("compile s", "compile_s", ".1f"),
                       ("GFLOP/img", "gflop_img", ".3f"), ("of matmul", "frac", ".1%")]))


def _main_network(s: Settings) -> str:
    return s.scaling_network


def _decode_maps(bench: Bench, s: Settings) -> dict:
    """Network maps (batch decode_batch, size x size) with quality rescaled to have peaks above 0.2."""
    np = bench.np
    shape = (s.decode_batch, s.size, s.size, 1)
    compiled, _, _ = bench.forward(_main_network(s), shape)
    _, variables, _ = bench.network(_main_network(s))
    out = bench.jax.device_get(compiled(variables, bench.inputs(shape, seed=1)[1]))
    maps = {k: np.asarray(v[..., 0]) for k, v in out.items()}
    q = maps["quality"]
    maps["quality"] = ((q - q.mean()) / (q.std() + 1e-6) * 0.3 + 0.3).astype(np.float32)
    return maps


def decode_section(bench: Bench, s: Settings) -> dict:
    from jaxgrasp.decode import decode_maps
    from jaxgrasp.device_decode import decode_batch, decode_device

    jax = bench.jax
    maps = _decode_maps(bench, s)
    on_device = jax.device_put(maps)
    b, k, d = s.decode_batch, s.top_k, s.min_distance

    def host():
        for i in range(b):
            decode_maps({n: v[i] for n, v in maps.items()}, max_grasps=k, min_distance=d)

    def device(precision):
        return lambda: jax.block_until_ready(decode_device(on_device, k, d, precision=precision))

    compile_s = {}
    for precision in ("float64", "float32"):
        start = time.perf_counter()
        device(precision)()
        compile_s[precision] = time.perf_counter() - start
    fns = {"host (scipy)": host, "device float64": device("float64"), "device float32": device("float32"),
           "device float64 + Grasp lists": lambda: decode_batch(on_device, k, d)}
    times = interleaved(fns, s.decode_repeats, warmup=1)
    per_image = {n: {key: v / b if key.endswith("_ms") else v for key, v in stats_ms(t).items()}
                 for n, t in times.items()}
    same = [[(g.x, g.y) for g in gs] for gs in decode_batch(on_device, k, d)] == [
        [(g.x, g.y) for g in decode_maps({n: v[i] for n, v in maps.items()}, max_grasps=k, min_distance=d)]
        for i in range(b)]
    return {"batch": b, "size": s.size, "top_k": k, "min_distance": d, "per_image": per_image,
            "first_call_s": compile_s, "device_float64_matches_host": same,
            "speedup_device_float64": per_image["host (scipy)"]["median_ms"] / per_image["device float64"]["median_ms"],
            "speedup_device_float32": per_image["host (scipy)"]["median_ms"] / per_image["device float32"]["median_ms"]}


def detect_section(bench: Bench, s: Settings) -> dict:
    try:
        from jaxgrasp.detect import GraspDetector
        from jaxgrasp.frames import InputSpec
    except ImportError as exc:
        return {"skipped": f"jaxgrasp.detect not available ({exc})"}
    np = bench.np
    h, w = s.frame
    rows, cols = np.mgrid[:h, :w]
    depth = (0.75 - 0.05 * np.exp(-((rows - h / 2) ** 2 + (cols - w / 2) ** 2) / (2 * (h / 10) ** 2)))
    depth = depth.astype(np.float32)
    depth[5:9, 10:30] = np.nan  # a hole to in-paint, as real frames have
    out = {"frame": [h, w], "network": _main_network(s), "rows": []}
    try:
        for size in s.detect_input_sizes:
            spec = InputSpec(input_size=size, crop_size=min(300, h, w))  # GG-CNN's 300 px centre crop
            compiled, _, _ = bench.forward(out["network"], (1, size, size, 1), folded=True)
            variables = bench.variables(out["network"], folded=True)  # as GraspDetector.from_checkpoint runs
            jax = bench.jax

            def predict(x, compiled=compiled, variables=variables, jax=jax):
                return {k: np.asarray(v) for k, v in jax.device_get(compiled(variables, x)).items()}

            detector = GraspDetector(predict=predict, spec=spec, source="benchmark (random weights)")
            times = interleaved({"detect": lambda detector=detector: detector.detect(depth=depth, max_grasps=s.top_k)},
                                s.repeats, s.warmup)
            out["rows"].append({"input_size": size, "crop_size": spec.crop_size, **stats_ms(times["detect"])})
    except Exception as exc:  # the detector is new; report rather than lose the other sections
        out["error"] = f"{type(exc).__name__}: {exc}"
    return out


def scaling_section(bench: Bench, s: Settings, name: str | None = None, sizes=None) -> list[dict]:
    name = name or s.scaling_network
    rows = []
    for h, w in sizes or s.scaling_sizes:
        shape = (1, h, w, 1)
        _, compile_s, flops = bench.forward(name, shape)
        st = {k: stats_ms(v) for k, v in interleaved(bench.timers(name, shape), s.repeats, s.warmup).items()}
        rows.append({"network": name, "height": h, "width": w, "megapixels": h * w / 1e6, "compile_s": compile_s,
                     "flops": flops, "stats": st,
                     "ms_per_megapixel": {k: v["median_ms"] / (h * w / 1e6) for k, v in st.items()}})
    return rows


# ------------------------------------------------------------------------------------------ malloc
def malloc_child(network: str, size: int, repeats: int) -> None:
    """One configuration's numbers, as one JSON line on stdout (the allocator was set up in main)."""
    bench = Bench()
    shape = (1, size, size, 1)
    times = interleaved({k: v for k, v in bench.timers(network, shape).items() if k != "torch-channels_last"},
                        repeats, warmup=3)
    print(json.dumps({"allocator": runtime.allocator_description(),
                      **{k: stats_ms(v)["median_ms"] for k, v in times.items()}}))


def malloc_section(s: Settings, threads: int | None) -> dict:
    base = {k: v for k, v in os.environ.items() if not (k.startswith("MALLOC_") and k.endswith("_"))
            and k not in (runtime.NO_TUNING_ENV, "LD_PRELOAD")}
    configs = {"stock glibc": {**base, runtime.NO_TUNING_ENV: "1"},
               "env MALLOC_*": {**base, runtime.NO_TUNING_ENV: "1", **MALLOC_ENV},
               "mallopt in-process": dict(base)}
    # The children share a compilation cache (compile time is measured in the parent, not here).
    cache = tempfile.mkdtemp(prefix="jaxgrasp-bench-xla-")
    for env in configs.values():
        env.setdefault("JAX_COMPILATION_CACHE_DIR", cache)
        env.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    runs: dict[str, list[dict]] = {k: [] for k in configs}
    cmd = [sys.executable, str(pathlib.Path(__file__).resolve()), "--malloc-child", "--child-network",
           s.scaling_network, "--child-size", str(s.malloc_size), "--child-repeats", str(s.malloc_repeats)]
    if threads:
        cmd += ["--threads", str(threads)]
    try:
        for _ in range(s.malloc_rounds):
            for name, env in configs.items():
                proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
                if proc.returncode != 0:
                    raise RuntimeError(f"malloc child {name!r} failed:\n{proc.stderr[-2000:]}")
                runs[name].append(json.loads(proc.stdout.strip().splitlines()[-1]))
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    out = {"network": s.scaling_network, "size": s.malloc_size, "batch": 1, "rounds": s.malloc_rounds, "configs": {}}
    for name, rs in runs.items():
        out["configs"][name] = {"allocator": rs[0]["allocator"],
                                "jax_ms": sorted(r["jax"] for r in rs)[len(rs) // 2],
                                "torch_nchw_ms": sorted(r["torch-nchw"] for r in rs)[len(rs) // 2]}
    stock = out["configs"]["stock glibc"]
    for c in out["configs"].values():
        c["jax_speedup"] = stock["jax_ms"] / c["jax_ms"]
        c["torch_speedup"] = stock["torch_nchw_ms"] / c["torch_nchw_ms"]
    return out


# ------------------------------------------------------------------------------------------ main
def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny sizes and 2 repeats: a smoke run (seconds)")
    parser.add_argument("--out", default=None, help="JSON path (default benchmarks/results/inference[-quick].json)")
    parser.add_argument("--repeats", type=int, default=None, help="timed calls per measurement")
    parser.add_argument("--no-tune", action="store_true", help="leave glibc malloc as it is (no mallopt)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: the cores; XLA always uses one per core)")
    parser.add_argument("--skip-malloc", action="store_true", help="skip the malloc comparison (child processes)")
    parser.add_argument("--malloc-only", action="store_true", help="run only the malloc comparison")
    parser.add_argument("--detector-only", action="store_true",
                        help="run only the detector's batch-1 latency (the recipe's network, folded, 224 and 300 px)")
    parser.add_argument("--runtimes", action="store_true",
                        help="run only the runtimes comparison (each runtime in a child process; with accuracy)")
    parser.add_argument("--runtime-child", nargs=5, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--malloc-child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--child-network", default=SCALING_NETWORK, help=argparse.SUPPRESS)
    parser.add_argument("--child-size", type=int, default=300, help=argparse.SUPPRESS)
    parser.add_argument("--child-repeats", type=int, default=15, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.runtime_child:  # before torch or JAX start: this process runs one runtime alone
        from _runtimes import child_main

        kind, name, files, repeats, warmup = args.runtime_child
        child_main(kind, name, files, int(repeats), int(warmup))
        return {}

    # As the entry points do, before JAX and torch start: one XLA host device per core ('jax-mesh' splits a
    # batch over them; the other JAX rows run on one) and glibc malloc tuned (JAXGRASP_NO_TUNING=1: neither).
    # A malloc child keeps one device, as its stock-glibc sibling (JAXGRASP_NO_TUNING=1) has.
    runtime.configure_cpu(host_devices=1 if args.malloc_child else None, tune_malloc=not args.no_tune)
    import torch

    torch.set_num_threads(args.threads or runtime.cpu_count())
    if args.malloc_child:
        malloc_child(args.child_network, args.child_size, args.child_repeats)
        return {}

    s = QUICK if args.quick else Settings()
    if args.repeats:
        s = dataclasses.replace(s, repeats=args.repeats, decode_repeats=args.repeats, malloc_repeats=args.repeats)
    env = environment(runtime.allocator_description())
    print_environment(env)
    result: dict = {"benchmark": "inference", "quick": args.quick, "environment": env,
                    "settings": dataclasses.asdict(s)}
    start = time.perf_counter()
    sections: dict[str, float] = {}
    mark = [start]

    def lap(name: str) -> None:
        now = time.perf_counter()
        sections[name] = now - mark[0]
        mark[0] = now

    if args.runtimes or not (args.quick or args.malloc_only or args.detector_only):
        from _runtimes import print_runtimes, runtimes_section

        print("\n== the shipped models on each runtime, each in its own process ==")
        result["runtimes"] = runtimes_section(
            repeats=2 if args.quick else (args.repeats or 40), warmup=1 if args.quick else 5,
            rounds=1 if args.quick else 2, accuracy=not args.quick, int8=not args.quick)
        print_runtimes(result["runtimes"])
        lap("runtimes")
    if not (args.malloc_only or args.runtimes):
        bench = Bench()
        if not args.detector_only:
            peak = matmul_flops(s.matmul_n)
            result["matmul"] = peak
            print(f"\nfloat32 matmul {s.matmul_n}^2: {peak['flops_per_s'] / 1e9:.1f} GFLOP/s (best of 5)")
            lap("matmul")

            print(f"\n== forward, {s.size}x{s.size} depth, random weights ==")
            result["forward"] = forward_section(bench, s, peak["flops_per_s"])
            print_forward(result["forward"])
            print("max |jax - torch| (unfolded, folded) per network/batch: "
                  + ", ".join(f"{r['network']}/{r['batch']}: {r['max_abs_diff_jax_torch']:.1e}, "
                              f"{r['max_abs_diff_jax_folded_torch']:.1e}" for r in result["forward"]))
            lap("forward")

            print(f"\n== grasp decoding, per image ({s.decode_batch} maps of {s.size}x{s.size}, top {s.top_k}, "
                  f"min_distance {s.min_distance}) ==")
            result["decode"] = dec = decode_section(bench, s)
            print(table([{"impl": k, **v} for k, v in dec["per_image"].items()],
                        [("decoder", "impl", ""), ("median ms/img", "median_ms", ".3f"), ("q1", "q1_ms", ".3f"),
                         ("q3", "q3_ms", ".3f"), ("min", "min_ms", ".3f"), ("max", "max_ms", ".3f")]))
            print(f"device float64 grasps == host grasps: {dec['device_float64_matches_host']}; speed-up "
                  f"{dec['speedup_device_float64']:.1f}x (float64), {dec['speedup_device_float32']:.1f}x (float32)")
            lap("decode")

            print(f"\n== GraspDetector.detect on a {s.frame[1]}x{s.frame[0]} frame ==")
            result["detect"] = det = detect_section(bench, s)
            if "skipped" in det:
                print(det["skipped"])
            else:
                if det["rows"]:
                    print(table(det["rows"], [("input", "input_size", "d"), ("crop", "crop_size", "d"),
                                              ("median ms", "median_ms", ".2f"), ("q1", "q1_ms", ".2f"),
                                              ("q3", "q3_ms", ".2f"), ("min", "min_ms", ".2f")]))
                if "error" in det:
                    print(f"detect failed: {det['error']}")
            lap("detect")

            print(f"\n== latency against input size, {s.scaling_network}, batch 1 ==")
            result["scaling"] = sc = scaling_section(bench, s)
            print(table([{"size": f"{r['height']}x{r['width']}", "mpx": r["megapixels"], "impl": k, **v,
                          "ms_mpx": r["ms_per_megapixel"][k]} for r in sc for k, v in r["stats"].items()],
                        [("size", "size", ""), ("Mpx", "mpx", ".3f"), ("impl", "impl", ""),
                         ("median ms", "median_ms", ".2f"),
                         ("q1", "q1_ms", ".2f"), ("q3", "q3_ms", ".2f"), ("ms/Mpx", "ms_mpx", ".1f")]))
            lap("scaling")

        print(f"\n== the detector ({s.detector_network}: TrainConfig's network, BatchNorms folded), batch 1 ==")
        result["detector"] = dr = scaling_section(bench, s, s.detector_network, [(z, z) for z in s.detector_sizes])
        for r in dr:
            r["ratio_jax_folded_over_torch_channels_last"] = (r["stats"]["jax-folded"]["median_ms"]
                                                              / r["stats"]["torch-channels_last"]["median_ms"])
        print(table([{"size": r["height"], "impl": k, **v,
                      "ratio": r["ratio_jax_folded_over_torch_channels_last"] if k == "jax-folded" else None}
                     for r in dr for k, v in r["stats"].items()],
                    [("size", "size", "d"), ("impl", "impl", ""), ("median ms", "median_ms", ".2f"),
                     ("q1", "q1_ms", ".2f"), ("q3", "q3_ms", ".2f"), ("folded/torch channels_last", "ratio", ".2f")]))
        lap("detector")
    if not (args.skip_malloc or args.detector_only or args.runtimes):
        print(f"\n== glibc malloc tuning ({s.scaling_network}, {s.malloc_size}x{s.malloc_size}, batch 1, "
              f"child processes, median of {s.malloc_rounds} round(s)) ==")
        result["malloc"] = m = malloc_section(s, args.threads)
        print(table([{"config": k, **v} for k, v in m["configs"].items()],
                    [("config", "config", ""), ("allocator", "allocator", ""), ("jax ms", "jax_ms", ".2f"),
                     ("x stock", "jax_speedup", ".2f"), ("torch ms", "torch_nchw_ms", ".2f"),
                     ("x stock", "torch_speedup", ".2f")]))
        lap("malloc")
    result["seconds"] = time.perf_counter() - start
    result["section_seconds"] = sections
    name = ("inference" + ("-detector" if args.detector_only else "") + ("-runtimes" if args.runtimes else "")
            + ("-quick" if args.quick else ""))
    out = args.out or RESULTS / f"{name}.json"
    print(f"\nwrote {write_json(result, out)} ({result['seconds']:.0f} s)")
    return result


if __name__ == "__main__":
    main()
