"""What both benchmark scripts share: the environment line, interleaved timing, statistics, tables, JSON.

Kept free of JAX and torch imports so that a script can tune the allocator (jaxgrasp.runtime) before
either library starts.
"""

from __future__ import annotations

import json
import pathlib
import platform
import statistics
import time
from typing import Callable, Mapping

RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def environment(allocator: str) -> dict:
    """Device, cores, allocator, threads and library versions, as every table's header prints them."""
    import flax
    import jax
    import jaxlib
    import torch

    from jaxgrasp.runtime import cpu_count

    dev = jax.devices()[0]
    return {
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "jax_devices": jax.device_count(),
        "cpu_model": _cpu_model(),
        "cores": cpu_count(),
        "allocator": allocator,
        "torch_threads": torch.get_num_threads(),
        "xla_threads": "XLA's default intra-op pool (one thread per core)",
        "python": platform.python_version(),
        "jax": jax.__version__, "jaxlib": jaxlib.__version__, "flax": flax.__version__, "torch": torch.__version__,
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def print_environment(env: Mapping) -> None:
    print(f"device {env['device']} ({env['jax_devices']} JAX device(s)), {env['cores']} cores ({env['cpu_model']})")
    print(f"allocator: {env['allocator']}; threads: torch {env['torch_threads']}, {env['xla_threads']}")
    print(f"jax {env['jax']}, jaxlib {env['jaxlib']}, flax {env['flax']}, torch {env['torch']}, "
          f"python {env['python']}")


def interleaved(fns: Mapping[str, Callable[[], object]], repeats: int, warmup: int = 2) -> dict[str, list[float]]:
    """Seconds per call of each function, run in turn (order rotated every round) after `warmup` calls of
    each, so that drift of the machine (another job, thermal) affects all of them alike. Each function must
    block until its result is ready."""
    names = list(fns)
    for _ in range(warmup):
        for n in names:
            fns[n]()
    times: dict[str, list[float]] = {n: [] for n in names}
    for r in range(repeats):
        order = names[r % len(names):] + names[:r % len(names)]
        for n in order:
            start = time.perf_counter()
            fns[n]()
            times[n].append(time.perf_counter() - start)
    return times


def stats_ms(seconds: list[float]) -> dict:
    """Median, quartiles (IQR), min and max in milliseconds."""
    ms = sorted(s * 1e3 for s in seconds)
    if len(ms) >= 2:
        q1, _, q3 = statistics.quantiles(ms, n=4, method="inclusive")
    else:
        q1 = q3 = ms[0]
    return {"median_ms": statistics.median(ms), "q1_ms": q1, "q3_ms": q3, "min_ms": ms[0], "max_ms": ms[-1],
            "repeats": len(ms)}


def table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A plain-text table; columns are (header, key, format)."""
    cells = [[h for h, _, _ in columns]]
    for row in rows:
        cells.append([("" if row.get(k) is None else format(row[k], f) if f else str(row[k]))
                      for _, k, f in columns])
    widths = [max(len(c[i]) for c in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(line, widths)))
             for line in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def write_json(result: dict, path: str | pathlib.Path) -> pathlib.Path:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2, default=float) + "\n")
    return path


def finish(result: dict, name: str, out: str | None, start: float) -> dict:
    """Record the run's seconds, write `out` (default results/<name>[-quick].json), say where."""
    result["seconds"] = time.perf_counter() - start
    path = write_json(result, out or RESULTS / f"{name}{'-quick' if result.get('quick') else ''}.json")
    print(f"\nwrote {path} ({result['seconds']:.0f} s)")
    return result
