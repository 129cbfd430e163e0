"""Process set-up for CPU runs: XLA host devices and glibc malloc tuning, done before JAX starts its backend.

Why: XLA's CPU backend (and torch's) allocate and free large activation buffers on every call. glibc serves
allocations above its mmap threshold with fresh mmap'd pages, and returns the top of the heap to the OS
beyond its trim threshold, so every call pays page faults on memory it just gave back. Setting
MALLOC_MMAP_MAX_=0 and a large MALLOC_TRIM_THRESHOLD_ in the environment avoids that but has to happen
before the process starts; `tune_glibc_malloc` does the same from inside a running process with mallopt(3),
which applies to allocations made afterwards. `benchmarks/inference.py --malloc-only` measures both.

`configure_cpu` is meant for entry points, called first thing (it does not import JAX):

    from jaxgrasp.runtime import configure_cpu
    configure_cpu()          # N host devices (N = cores) when on CPU, malloc tuned
"""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib.util
import logging
import os
import sys

logger = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1  # glibc <malloc.h>
M_MMAP_MAX = -4
TRIM_THRESHOLD = 2**31 - 1  # the largest int mallopt takes (~2 GiB): in practice never trim
HOST_DEVICE_FLAG = "--xla_force_host_platform_device_count"
NO_TUNING_ENV = "JAXGRASP_NO_TUNING"
_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu")

_malloc_state: str | None = None  # what tune_glibc_malloc did in this process, for `allocator_description`


def cpu_count() -> int:
    """Cores this process may run on (the affinity mask, not the machine's total)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def preloaded_allocator() -> str | None:
    """'tcmalloc' or 'jemalloc' when one is preloaded (LD_PRELOAD or already mapped), else None."""
    names = os.environ.get("LD_PRELOAD", "")
    try:
        with open("/proc/self/maps") as f:
            names += f.read()
    except OSError:
        pass
    for name in ("tcmalloc", "jemalloc"):
        if name in names:
            return name
    return None


def _platform_is_cpu() -> bool:
    """True when JAX will run on the CPU: JAX_PLATFORMS says so, or no accelerator plugin is installed."""
    platforms = os.environ.get("JAX_PLATFORMS") or os.environ.get("JAX_PLATFORM_NAME") or ""
    if platforms:
        return platforms.split(",")[0].strip().lower() == "cpu"
    return not any(importlib.util.find_spec(m) is not None for m in _ACCELERATOR_PLUGINS)


def _jax_backend_started() -> bool:
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge

    return bool(xla_bridge.backends_are_initialized())


def set_host_devices(n: int) -> bool:
    """Add --xla_force_host_platform_device_count=n to XLA_FLAGS unless the user already set the flag.

    Returns whether the flag was added. Raises when JAX's backend has started (the flag would be ignored).
    """
    if n < 1:
        raise ValueError(f"set_host_devices: need n >= 1 devices, got {n}")
    flags = os.environ.get("XLA_FLAGS", "")
    if HOST_DEVICE_FLAG in flags:
        return False
    if _jax_backend_started():
        raise RuntimeError(f"set_host_devices({n}): JAX's backend has already started, so {HOST_DEVICE_FLAG} "
                           "would have no effect; call jaxgrasp.runtime.configure_cpu() before any JAX computation")
    os.environ["XLA_FLAGS"] = f"{flags} {HOST_DEVICE_FLAG}={n}".strip()
    return True


def tune_glibc_malloc(trim_threshold: int = TRIM_THRESHOLD) -> str:
    """mallopt(M_MMAP_MAX, 0) and mallopt(M_TRIM_THRESHOLD, trim_threshold) in this process (what
    MALLOC_MMAP_MAX_=0 MALLOC_TRIM_THRESHOLD_=... do at start-up). Returns what it did, in words; skipped
    with tcmalloc/jemalloc preloaded, off glibc, or when JAXGRASP_NO_TUNING=1."""
    global _malloc_state
    if os.environ.get(NO_TUNING_ENV) == "1":
        _malloc_state = f"untouched ({NO_TUNING_ENV}=1)"
    elif (other := preloaded_allocator()) is not None:
        _malloc_state = f"{other} (preloaded; mallopt skipped)"
    else:
        libc_name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(libc_name or "libc.so.6")
            mallopt = libc.mallopt
        except (OSError, AttributeError):
            _malloc_state = "untouched (no glibc mallopt)"
        else:
            mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
            ok = mallopt(M_MMAP_MAX, 0) == 1 and mallopt(M_TRIM_THRESHOLD, int(trim_threshold)) == 1
            _malloc_state = (f"glibc, mallopt(M_MMAP_MAX=0, M_TRIM_THRESHOLD={int(trim_threshold)})" if ok
                             else "glibc (mallopt refused the settings)")
    return _malloc_state


def allocator_description() -> str:
    """The allocator this process runs on, in words: preloaded tcmalloc/jemalloc, glibc tuned by
    `tune_glibc_malloc`, glibc tuned by MALLOC_* environment variables, or stock glibc."""
    if _malloc_state is not None and not _malloc_state.startswith("untouched"):
        return _malloc_state
    other = preloaded_allocator()
    if other is not None:
        return f"{other} (preloaded)"
    env = {k: v for k, v in os.environ.items() if k.startswith("MALLOC_") and k.endswith("_")}
    if env:
        return "glibc, env " + " ".join(f"{k}={v}" for k, v in sorted(env.items()))
    return "glibc (defaults)"


def configure_cpu(host_devices: int | None = None, tune_malloc: bool = True) -> dict:
    """Set-up for CPU runs, to call before JAX starts its backend (see the module docstring).

    host_devices: XLA host devices for data parallelism (default: the number of cores); only on the CPU
    platform, only when XLA_FLAGS does not already set it, and with a warning (not set) when JAX's backend
    has started. tune_malloc: glibc mallopt as in `tune_glibc_malloc`.
    Everything is skipped with JAXGRASP_NO_TUNING=1. Returns what was done: {'host_devices', 'malloc'}.
    """
    done: dict = {"host_devices": None, "malloc": None}
    if os.environ.get(NO_TUNING_ENV) == "1":
        done["malloc"] = f"untouched ({NO_TUNING_ENV}=1)"
        return done
    if _platform_is_cpu():
        n = cpu_count() if host_devices is None else int(host_devices)
        try:
            if set_host_devices(n):
                done["host_devices"] = n
        except RuntimeError as exc:  # too late for the flag; the malloc tuning still helps
            logger.warning("configure_cpu: %s", exc)
    elif host_devices is not None:
        logger.info("configure_cpu: not on the CPU platform, host_devices=%s ignored", host_devices)
    if tune_malloc:
        done["malloc"] = tune_glibc_malloc()
    return done
