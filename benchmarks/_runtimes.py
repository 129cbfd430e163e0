"""benchmarks/inference.py --runtimes: the shipped models on each runtime a robot PC may run, each runtime
alone in a child process of its own (as a robot runs it: interleaved in one process, torch's and XLA's
thread pools fight), then each runtime's accuracy on the real by-source validation crops.

Runtimes: jax-folded (GraspDetector.pretrained(runtime='jax'): the weights, BatchNorms folded), onnxruntime (the
shipped float32 ONNX export), onnxruntime-int8 (ONNX Runtime's static QDQ quantisation of it, calibrated on real
training crops: `jaxgrasp.pretrained.build`; the shipped file where there is one), torch-nchw (the torch export
of `train.export`, run by GraspDetector.from_export as a robot would), torch-channels_last (the same module and
input in channels_last) and torch-folded-cl (channels_last with its BatchNorms folded into the convolutions by
torch.fx's `fuse`, as JAX's are: what the profile of the export says its time goes to).
Per model at its shipped input size: batch-1 latency of the network alone (the prepared input of a real
640x480 frame) and of `GraspDetector.detect` end to end on that frame (crop, network, decoding), median and
quartiles over `repeats`, in `rounds` rounds that alternate the runtimes' order.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

HERE = pathlib.Path(__file__).resolve().parent
REPO = HERE.parent
FRAME = REPO.parent / "shared" / "data" / "real" / "cornell" / "01"
CROPS = REPO.parent / "shared" / "data" / "real" / "cornell-crops-train"
RUNTIMES = ("jax-folded", "onnxruntime", "onnxruntime-int8", "torch-nchw", "torch-channels_last", "torch-folded-cl")
SCORED = "cbam-aspp-squeezenet-cornell-rgb"  # the model with a real validation set


def real_frame():
    """(depth m, rgb, what) of the frame every runtime detects on."""
    if (FRAME / "pcd0100d.tiff").is_file():
        from jaxgrasp.data.images import read_depth, read_rgb

        return read_depth(FRAME / "pcd0100d.tiff"), read_rgb(FRAME / "pcd0100r.png"), "real Cornell pcd0100 (640x480)"
    from jaxgrasp.data.synthetic import generate_sample

    s = generate_sample(0, 0)
    return s.depth, s.rgb, "synthetic scene 0 (640x480; no ../shared)"


# ------------------------------------------------------------------------------------------ artefacts (parent)
def prepare(folder: pathlib.Path, int8: bool) -> dict:
    """The files the children load: each model's torch export and (int8) the RGB model's int8 ONNX export."""
    from jaxgrasp import pretrained
    from jaxgrasp.export import export_checkpoint

    files: dict = {}
    for name in pretrained.names():
        files[f"torch:{name}"] = str(export_checkpoint(pretrained.reference(name), "torch",
                                                       folder / f"{name}.safetensors").path)
    if pretrained.get(SCORED).export("onnxruntime-int8") is not None:  # shipped: measure the shipped file
        files[f"onnxruntime-int8:{SCORED}"] = str(pretrained.verified_export(SCORED, "onnxruntime-int8"))
    elif int8 and CROPS.is_dir():
        from jaxgrasp.pretrained.build import calibration_images, quantize_int8

        images = calibration_images(SCORED, CROPS)
        files[f"onnxruntime-int8:{SCORED}"] = str(quantize_int8(pretrained.verified_export(SCORED),
                                                                folder / f"{SCORED}.int8.onnx", images))
    return files


# ------------------------------------------------------------------------------------------ children
def detector(runtime: str, name: str, files: dict):
    """The GraspDetector of a shipped model on `runtime` (None: this runtime has no file for the model)."""
    import dataclasses

    from jaxgrasp.detect import GraspDetector

    if runtime == "jax-folded":
        return GraspDetector.pretrained(name, runtime="jax")
    if runtime == "onnxruntime":
        return GraspDetector.pretrained(name, runtime="onnxruntime")
    if runtime == "onnxruntime-int8":
        path = files.get(f"onnxruntime-int8:{name}")
        return None if path is None else GraspDetector.from_export(path)
    d = GraspDetector.from_export(files[f"torch:{name}"])
    if runtime == "torch-nchw":
        return d
    import json as _json

    import numpy as np
    import torch
    from safetensors.torch import load_file

    from jaxgrasp.export_runtime import sidecar_path
    from jaxgrasp.torch.networks import from_config

    path = files[f"torch:{name}"]
    sidecar = _json.loads(sidecar_path(path).read_text())
    net = from_config(sidecar).eval()
    net.load_state_dict(load_file(path))
    if runtime == "torch-folded-cl":
        from torch.fx.experimental.optimization import fuse

        net = fuse(net)
    net = net.to(memory_format=torch.channels_last)
    names = sidecar["outputs"]

    def predict(x):
        inp = torch.from_numpy(np.ascontiguousarray(np.asarray(x, np.float32))).permute(0, 3, 1, 2)  # NHWC memory
        with torch.inference_mode():
            outs = net(inp.contiguous(memory_format=torch.channels_last))
        return {k: v.permute(0, 2, 3, 1).numpy() for k, v in zip(names, outs)}

    return dataclasses.replace(d, predict=predict, source=f"{d.source} {runtime.removeprefix('torch-')}")


def time_child(runtime: str, files: dict, repeats: int, warmup: int, profile: bool) -> dict:
    """One runtime's figures, alone in this process."""
    from _common import interleaved, stats_ms

    from jaxgrasp import pretrained
    from jaxgrasp.frames import prepare_frame

    threads = None
    if runtime.startswith("torch"):
        import torch

        from jaxgrasp import runtime as rt

        torch.set_num_threads(rt.cpu_count())
        threads = torch.get_num_threads()
    depth, rgb, _ = real_frame()
    out = {"runtime": runtime, "models": {}, "torch_threads": threads}
    for name in pretrained.names():
        d = detector(runtime, name, files)
        if d is None:
            continue
        x = prepare_frame(d.spec, depth if "depth" in d.spec.channels else None,
                          rgb if "rgb" in d.spec.channels else None, None).image[None]
        start = time.perf_counter()
        d.predict(x)
        first = time.perf_counter() - start
        times = interleaved({"network": lambda d=d, x=x: d.predict(x),
                             "detect": lambda d=d: d.detect(depth=depth, rgb=rgb)}, repeats, warmup)
        row = {"input_size": d.spec.input_size, "source": d.source, "first_call_s": first,
               **{k: stats_ms(v) for k, v in times.items()}}
        if profile and runtime.startswith("torch"):
            row["profile"] = torch_profile(d, x)
        out["models"][name] = row
    return out


def torch_profile(d, x, calls: int = 20) -> list[dict]:
    """The torch ops that take the network's time (self CPU time over `calls` batch-1 calls)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            d.predict(x)
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events) or 1
    return [{"op": e.key, "ms_per_call": e.self_cpu_time_total / 1e3 / calls,
             "share": e.self_cpu_time_total / total, "count_per_call": e.count / calls} for e in events[:6]]


def accuracy_child(runtime: str, files: dict) -> dict:
    from jaxgrasp.pretrained.build import score_runtime

    d = detector(runtime, SCORED, files)
    if d is None:
        return {"runtime": runtime, "skipped": "no file"}
    return {"runtime": runtime, **score_runtime(SCORED, d.predict, CROPS)}


def child_main(kind: str, runtime: str, files_json: str, repeats: int, warmup: int) -> None:
    from jaxgrasp import runtime as rt

    rt.configure_cpu(host_devices=1)  # as GraspDetector runs on a robot: one device, the cores for XLA's pool
    files = json.loads(files_json)
    out = (time_child(runtime, files, repeats, warmup, profile=True) if kind == "time"
           else accuracy_child(runtime, files))
    print("RESULT " + json.dumps(out))


# ------------------------------------------------------------------------------------------ parent
def _run_child(kind: str, runtime: str, files: dict, repeats: int, warmup: int) -> dict:
    cmd = [sys.executable, str(HERE / "inference.py"), "--runtime-child", kind, runtime, json.dumps(files),
           str(repeats), str(warmup)]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS",)}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, env=env, cwd=REPO)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{kind} child {runtime} failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def runtimes_section(repeats: int, warmup: int, rounds: int, accuracy: bool, int8: bool, say=print) -> dict:
    from jaxgrasp import pretrained

    _, _, frame = real_frame()
    with tempfile.TemporaryDirectory(prefix="jaxgrasp-runtimes-") as tmp:
        start = time.perf_counter()
        files = prepare(pathlib.Path(tmp), int8)
        say(f"prepared the torch exports{' and the int8 export' if len(files) > len(pretrained.names()) else ''} "
            f"in {time.perf_counter() - start:.0f} s")
        timed: dict = {r: [] for r in RUNTIMES}
        for k in range(rounds):
            order = RUNTIMES if k % 2 == 0 else tuple(reversed(RUNTIMES))
            for runtime in order:
                timed[runtime].append(_run_child("time", runtime, files, repeats, warmup))
                say(f"  round {k + 1}: {runtime} done")
        scores = {}
        if accuracy and CROPS.is_dir():
            for runtime in ("jax-folded", "onnxruntime", "onnxruntime-int8", "torch-nchw"):
                scores[runtime] = _run_child("accuracy", runtime, files, 0, 0)
                say(f"  accuracy: {runtime} done")
    rows = []
    for runtime, runs in timed.items():
        for name in pretrained.names():
            per = [r["models"][name] for r in runs if name in r["models"]]
            if not per:
                continue
            best = min(per, key=lambda m: m["detect"]["median_ms"])  # the quieter round
            rows.append({"runtime": runtime, "model": name, "input_size": best["input_size"],
                         "network": best["network"], "detect": best["detect"],
                         "network_rounds_ms": [m["network"]["median_ms"] for m in per],
                         "detect_rounds_ms": [m["detect"]["median_ms"] for m in per],
                         "first_call_s": best["first_call_s"], "profile": best.get("profile")})
    for row in rows:
        ref = next(r for r in rows if r["runtime"] == "jax-folded" and r["model"] == row["model"])
        row["detect_over_jax"] = row["detect"]["median_ms"] / ref["detect"]["median_ms"]
        row["network_over_jax"] = row["network"]["median_ms"] / ref["network"]["median_ms"]
    out = {"frame": frame, "repeats": repeats, "rounds": rounds, "rows": rows}
    if scores:
        ref = scores["jax-folded"]
        acc = []
        for runtime, s in scores.items():
            if "skipped" in s:
                continue
            shifts = [max(abs(a[0] - b[0]), abs(a[1] - b[1])) for a, b in zip(ref["best"], s["best"]) if a and b]
            acc.append({"runtime": runtime, "top1": s["top1"], "top5": s.get("top5"), "crops": s["crops"],
                        "top1_points_vs_jax": 100 * (s["top1"] - ref["top1"]),
                        "same_verdict": sum(a == b for a, b in zip(ref["per_crop_top1"], s["per_crop_top1"])),
                        "best_grasp_max_shift_px": max(shifts) if shifts else None,
                        "best_grasp_moved": sum(x > 0.5 for x in shifts)})
        out["accuracy"] = acc
    return out


def print_runtimes(sec: dict) -> None:
    from _common import table

    print(f"frame: {sec['frame']}; best of {sec['rounds']} round(s) of {sec['repeats']} calls, each runtime in its "
          f"own process")
    print(table([{**r, "net": r["network"]["median_ms"], "net_q": f"{r['network']['q1_ms']:.1f}-"
                  f"{r['network']['q3_ms']:.1f}", "det": r["detect"]["median_ms"],
                  "det_q": f"{r['detect']['q1_ms']:.1f}-{r['detect']['q3_ms']:.1f}"} for r in sec["rows"]],
                [("model", "model", ""), ("px", "input_size", "d"), ("runtime", "runtime", ""),
                 ("network ms", "net", ".2f"), ("IQR", "net_q", ""), ("x jax", "network_over_jax", ".2f"),
                 ("detect ms", "det", ".2f"), ("IQR", "det_q", ""), ("x jax", "detect_over_jax", ".2f")]))
    for r in sec["rows"]:
        if r.get("profile"):
            ops = ", ".join(f"{p['op']} {p['share']:.0%}" for p in r["profile"][:4])
            print(f"  {r['runtime']} {r['model']}: {ops}")
    if sec.get("accuracy"):
        print(f"\naccuracy on the {sec['accuracy'][0]['crops']} real validation crops ({SCORED}):")
        print(table(sec["accuracy"], [("runtime", "runtime", ""), ("top-1", "top1", ".3f"), ("top-5", "top5", ".3f"),
                                      ("points vs jax", "top1_points_vs_jax", "+.1f"),
                                      ("same verdict", "same_verdict", "d"),
                                      ("best grasp moved >0.5 px", "best_grasp_moved", "d"),
                                      ("max shift px", "best_grasp_max_shift_px", ".2f")]))
