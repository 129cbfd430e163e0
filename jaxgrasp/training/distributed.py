"""Several training processes on JAX's own distributed runtime (`jax.distributed`): set-up and helpers.

A run of N processes is N copies of `train.pretrain` / `train.finetune`, each told the coordinator's address
(process 0's host and a free port), N and its own id, by flags or by the environment:

- flags `--coordinator HOST:PORT --num-processes N --process-id I` (`add_flags`);
- `JAXGRASP_COORDINATOR`, `JAXGRASP_NUM_PROCESSES`, `JAXGRASP_PROCESS_ID` (what `train.launch` sets);
- torchrun's `MASTER_ADDR`, `MASTER_PORT`, `WORLD_SIZE`, `RANK`;
- under SLURM (`srun` with more than one task) nothing: `jax.distributed.initialize` reads SLURM's variables.

`initialize` calls `jax.distributed.initialize` before JAX starts its backend, with gloo as the CPU
collectives (the cross-process all-reduces of the train step on CPU hosts). A process other than 0 first
checks that the coordinator's port answers, for at most `timeout` seconds, and raises
`CoordinatorUnreachableError` naming the address otherwise: JAX's own connect would abort the process
(a C++ fatal error) after its timeout, with a message about "another task" that does not say what is wrong.

What changes in a run of several processes (`jaxgrasp.training.loop.fit`): every process builds the same mesh
over all processes' devices, loads its own rows of every global batch (`process_shard`, read by
`jaxgrasp.data.pipeline.make_loader`), and the step assembles the global array
(`jax.make_array_from_process_local_data` in `put_batch`); every process takes part in the orbax saves (orbax
writes the replicated arrays and the JSON items from process 0); only process 0 writes logs, figures and
metrics and prints (`is_main`).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import socket
import time

logger = logging.getLogger(__name__)

COLLECTIVE_FLAG = "--xla_cpu_collective_timeout_seconds"
COLLECTIVE_TIMEOUT = 900  # seconds a CPU collective waits for the slowest process (first step: its compile)
DEFAULT_TIMEOUT = 120  # seconds a process waits for the coordinator (and JAX for all processes to register)
ENV = {"coordinator": "JAXGRASP_COORDINATOR", "num_processes": "JAXGRASP_NUM_PROCESSES",
       "process_id": "JAXGRASP_PROCESS_ID", "timeout": "JAXGRASP_INIT_TIMEOUT"}


class CoordinatorUnreachableError(ConnectionError):
    """A process could not reach the coordinator within its timeout."""


@dataclasses.dataclass(frozen=True)
class ProcessGroup:
    """Where a process stands in a run of several: the coordinator's HOST:PORT, the count and its id.
    `coordinator=None` with `auto=True`: let `jax.distributed.initialize` detect the cluster (SLURM)."""

    coordinator: str | None
    num_processes: int | None
    process_id: int | None
    timeout: int = DEFAULT_TIMEOUT
    auto: bool = False

    def __post_init__(self):
        if self.auto:
            return
        if self.coordinator is None or ":" not in self.coordinator:
            raise ValueError(f"--coordinator must be HOST:PORT, got {self.coordinator!r}")
        if self.num_processes is None or self.process_id is None:
            raise ValueError("a run of several processes needs the process count and this process's id "
                             "(--num-processes N --process-id I, or JAXGRASP_NUM_PROCESSES/JAXGRASP_PROCESS_ID)")
        if not 0 <= self.process_id < self.num_processes:
            raise ValueError(f"process id {self.process_id} is not in [0, {self.num_processes})")
        if self.timeout < 1:
            raise ValueError(f"the initialisation timeout must be >= 1 s, got {self.timeout}")


def add_flags(parser: argparse.ArgumentParser) -> None:
    """The flags of a run of several processes (each also read from the environment, see the module)."""
    group = parser.add_argument_group("several processes (jax.distributed; see jaxgrasp.training.distributed)")
    group.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                       help=f"process 0's address and a free port (env {ENV['coordinator']}, or MASTER_ADDR and "
                            "MASTER_PORT); none: one process, unless SLURM runs several tasks")
    group.add_argument("--num-processes", type=int, default=None,
                       help=f"processes in the run (env {ENV['num_processes']} or WORLD_SIZE)")
    group.add_argument("--process-id", type=int, default=None,
                       help=f"this process's id, 0 .. N-1 (env {ENV['process_id']} or RANK)")
    group.add_argument("--init-timeout", type=int, default=None,
                       help=f"seconds to wait for the coordinator and the other processes (env {ENV['timeout']}; "
                            f"default {DEFAULT_TIMEOUT})")


def _first(*values):
    return next((v for v in values if v not in (None, "")), None)


def group_from(args: argparse.Namespace | None = None, environ=None) -> ProcessGroup | None:
    """The process group the flags (first) or the environment describe; None for a run of one process."""
    env = os.environ if environ is None else environ
    get = (lambda name: getattr(args, name, None)) if args is not None else (lambda name: None)
    master = f"{env['MASTER_ADDR']}:{env['MASTER_PORT']}" if env.get("MASTER_ADDR") and env.get("MASTER_PORT") else None
    coordinator = _first(get("coordinator"), env.get(ENV["coordinator"]), master)
    count = _first(get("num_processes"), env.get(ENV["num_processes"]), env.get("WORLD_SIZE"))
    rank = _first(get("process_id"), env.get(ENV["process_id"]), env.get("RANK"))
    timeout = int(_first(get("init_timeout"), env.get(ENV["timeout"]), DEFAULT_TIMEOUT))
    if coordinator is None and count is None:
        if int(env.get("SLURM_NTASKS", "1")) > 1 and "SLURM_JOB_ID" in env:
            return ProcessGroup(None, None, None, timeout, auto=True)
        return None
    if count is not None and int(count) == 1 and coordinator is None:
        return None
    return ProcessGroup(coordinator, None if count is None else int(count), None if rank is None else int(rank),
                        timeout)


def wait_for_coordinator(address: str, timeout: float, *, what: str = "") -> None:
    """Return once a TCP connection to HOST:PORT succeeds; `CoordinatorUnreachableError` after `timeout` s."""
    host, port = address.rsplit(":", 1)
    host = host.strip("[]")
    deadline, last = time.monotonic() + timeout, None
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=min(2.0, timeout)):
                return
        except OSError as exc:
            last = exc
        if time.monotonic() >= deadline:
            raise CoordinatorUnreachableError(
                f"{what}could not reach the coordinator at {address} within {timeout:g} s ({last}). Start process 0 "
                "first (or all processes together), with the same --coordinator, and check the host, the port and "
                "the firewall.")
        time.sleep(0.25)


def initialize(group: ProcessGroup | None) -> bool:
    """`jax.distributed.initialize` for `group` (nothing for None), with gloo CPU collectives. Must run before
    any JAX computation. Returns whether this is a run of several processes."""
    if group is None:
        return False
    _collective_timeout(max(COLLECTIVE_TIMEOUT, group.timeout))
    import jax

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if group.auto:
        jax.distributed.initialize(initialization_timeout=group.timeout)
    else:
        if group.process_id != 0:
            wait_for_coordinator(group.coordinator, group.timeout,
                                 what=f"process {group.process_id} of {group.num_processes}: ")
        logger.info("process %d of %d: joining the run at %s (waiting up to %d s for all processes)",
                    group.process_id, group.num_processes, group.coordinator, group.timeout)
        jax.distributed.initialize(group.coordinator, group.num_processes, group.process_id,
                                   initialization_timeout=group.timeout)
    return jax.process_count() > 1


def _collective_timeout(seconds: int) -> None:
    """XLA's CPU collectives wait 30 s by default for every process to reach the first one (gloo's set-up);
    processes that compile at different speeds (a loaded machine, a cold cache) miss that. Set before JAX
    starts its backend, unless XLA_FLAGS already sets it."""
    flags = os.environ.get("XLA_FLAGS", "")
    if COLLECTIVE_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {COLLECTIVE_FLAG}={int(seconds)}".strip()


def initialize_from_args(args: argparse.Namespace) -> bool:
    """`initialize(group_from(args))`: what the training entry points call after parsing their flags."""
    return initialize(group_from(args))


def is_main() -> bool:
    """Whether this process writes the run's logs, figures and metrics (process 0; also a run of one)."""
    import jax

    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Wait until every process got here (nothing in a run of one process)."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


def process_shard(sharding, batch_size: int) -> tuple[int, int]:
    """(index, count): this process holds rows [index * B/count, (index + 1) * B/count) of every global batch
    of `batch_size` B under `sharding` (a batch sharding over all processes' devices). (0, 1) on one process."""
    import jax

    if jax.process_count() == 1:
        return 0, 1
    count = jax.process_count()
    held = sharding.addressable_devices_indices_map((batch_size,)).values()
    rows = sorted({(s[0].start or 0, s[0].stop) for s in held})
    start, stop = rows[0][0], rows[-1][1]
    if stop - start != batch_size // count or any(a[1] != b[0] for a, b in zip(rows, rows[1:])):
        raise ValueError(f"this process's devices hold rows {rows} of a batch of {batch_size}: not one contiguous "
                         f"block of {batch_size // count}; the mesh must give each process the same number of devices")
    return start // (batch_size // count), count


def to_host(tree):
    """numpy copies of a tree of arrays, also of arrays that span processes (gathered; replicated ones read
    from a local copy)."""
    import jax
    import numpy as np

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            if x.is_fully_replicated:
                return np.asarray(x.addressable_data(0))
            from jax.experimental import multihost_utils

            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x) if isinstance(x, jax.Array) else x

    return jax.tree_util.tree_map(one, tree)


def gather_batch(batch: dict) -> dict:
    """The global batch from each process's rows (numpy fields concatenated in process order); the batch
    itself on one process."""
    import jax

    if jax.process_count() == 1:
        return batch
    from jax.experimental import multihost_utils

    return {k: v for k, v in multihost_utils.process_allgather(dict(batch), tiled=True).items()}
