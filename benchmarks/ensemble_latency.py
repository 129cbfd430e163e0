"""What the shipped ensemble and --flip-average cost a robot: batch-1 `GraspDetector.detect` on a real 640x480
frame, the single RGB model against the ensemble, each plain and flip-averaged, side by side.

    python -m benchmarks.ensemble_latency [--runtimes onnxruntime jax] [--repeats 30]

Each runtime runs in a child process of its own (as a robot runs one); inside it the four detectors alternate
call by call after a warm-up, so a slow spell of the machine hits them alike. Prints the medians and their ratio
to the single model's plain call; writes benchmarks/results/ensemble_latency.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time

from benchmarks._common import RESULTS, _cpu_model, write_json

SINGLE = "cbam-aspp-squeezenet-cornell-rgb"
ENSEMBLE = "cbam-aspp-squeezenet-x3-cornell-rgb"


def child(runtime: str, repeats: int) -> dict:
    import numpy as np

    from benchmarks._runtimes import real_frame
    from jaxgrasp.detect import GraspDetector

    _, rgb, what = real_frame()
    detectors = {(name, flip): GraspDetector.pretrained(name, runtime=runtime, flip_average=flip)
                 for name in (SINGLE, ENSEMBLE) for flip in (False, True)}
    for d in detectors.values():  # warm-up: compiles, sessions, caches
        for _ in range(3):
            d.detect(rgb=rgb)
    times = {key: [] for key in detectors}
    for i in range(repeats):
        order = list(detectors.items())
        for key, d in (order if i % 2 == 0 else order[::-1]):
            t0 = time.perf_counter()
            d.detect(rgb=rgb)
            times[key].append(time.perf_counter() - t0)
    return {"runtime": runtime, "frame": what, "repeats": repeats,
            "median_ms": {f"{name}{' --flip-average' if flip else ''}": 1e3 * float(np.median(t))
                          for (name, flip), t in times.items()}}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ensemble_latency", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runtimes", nargs="+", default=["onnxruntime", "jax"])
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--out", default=str(RESULTS / "ensemble_latency.json"))
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.child, a.repeats)))
        return {}
    results = []
    for runtime in a.runtimes:
        done = subprocess.run([sys.executable, "-m", "benchmarks.ensemble_latency", "--child", runtime, "--repeats",
                               str(a.repeats)], capture_output=True, text=True, check=True,
                              cwd=pathlib.Path(__file__).resolve().parents[1])
        results.append(json.loads(done.stdout.strip().splitlines()[-1]))
    print("batch-1 GraspDetector.detect, median ms (ratio to the single model, plain)")
    for r in results:
        base = r["median_ms"][SINGLE]
        print(f"{r['runtime']} on {r['frame']}:")
        for key, ms in r["median_ms"].items():
            print(f"  {key:55s} {ms:7.1f} ms  x{ms / base:.2f}")
    from jaxgrasp.runtime import cpu_count

    out = {"environment": {"cpu_model": _cpu_model(), "cores": cpu_count()}, "results": results}
    write_json(out, a.out)
    print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main()
