"""jaxgrasp.runtime in fresh processes: the host-device flag, respect for the user's flags, malloc tuning."""

import json
import os
import subprocess
import sys

PROBE = """
import json, os
from jaxgrasp import runtime
done = runtime.configure_cpu({arg})
import jax
print(json.dumps({{"done": done, "devices": jax.device_count(), "flags": os.environ.get("XLA_FLAGS", ""),
                  "allocator": runtime.allocator_description()}}))
"""


def probe(arg="", **env):
    full = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXGRASP_NO_TUNING", "LD_PRELOAD")}
    full.update(JAX_PLATFORMS="cpu", **env)
    out = subprocess.run([sys.executable, "-c", PROBE.format(arg=arg)], env=full, capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_configure_cpu_sets_devices_and_mallopt():
    r = probe("host_devices=3")
    assert r["devices"] == 3 and r["done"]["host_devices"] == 3
    assert "--xla_force_host_platform_device_count=3" in r["flags"]
    assert r["done"]["malloc"].startswith("glibc, mallopt(M_MMAP_MAX=0, M_TRIM_THRESHOLD=")
    assert r["allocator"] == r["done"]["malloc"]


def test_default_is_one_device_per_core():
    r = probe("")
    assert r["devices"] == len(os.sched_getaffinity(0)) == r["done"]["host_devices"]


def test_user_flags_and_opt_out_win():
    r = probe("", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert r["devices"] == 2 and r["done"]["host_devices"] is None
    r = probe("host_devices=3", JAXGRASP_NO_TUNING="1", MALLOC_MMAP_MAX_="0")
    assert r["devices"] == 1 and r["done"] == {"host_devices": None, "malloc": "untouched (JAXGRASP_NO_TUNING=1)"}
    assert r["allocator"] == "glibc, env MALLOC_MMAP_MAX_=0"


def test_the_mesh_takes_the_most_devices_that_split_the_batch():
    from jaxgrasp.training.state import devices_for_batch

    assert devices_for_batch(4, 2) == 2
    assert devices_for_batch(4, 3) == 2  # 3 does not split 4
    assert devices_for_batch(5, 2) == 1
    assert devices_for_batch(8, 16) == 8
    assert devices_for_batch(6, 1) == 1
