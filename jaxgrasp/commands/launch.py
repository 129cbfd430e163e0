"""Run a training command as N processes on this machine: `python -m train.launch --processes 2 -- train.pretrain ...`.

Starts `python -m MODULE ARGS...` N times with JAXGRASP_COORDINATOR (127.0.0.1 and a free port),
JAXGRASP_NUM_PROCESSES and JAXGRASP_PROCESS_ID set (`jaxgrasp.training.distributed` reads them), each
pinned to its own share of the cores (with 2 processes on 2 cores: one core each, hence one XLA host device
each, `jaxgrasp.runtime.configure_cpu`). Prints each process's pid, waits for all, and when one fails stops
the others (SIGTERM, then SIGKILL after `--grace` seconds), so that no process waits on a dead peer until JAX's
heartbeat timeout. Exits with the first failure's status (0 when all succeeded). On several machines, start
one process per machine (or per GPU) with `--coordinator --num-processes --process-id` instead, or use SLURM.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time

from jaxgrasp.commands import module_of, prog_name
from jaxgrasp.runtime import cpu_count
from jaxgrasp.training.distributed import ENV

# `python -m MODULE ARGS` pinned to its cores first (in the child: no preexec_fn, whose fork is unsafe in a
# parent that has started JAX's threads, as the benchmarks have)
_BOOT = ("import os, runpy, sys; module, share = sys.argv[1], eval(sys.argv[2]); "
         "share and os.sched_setaffinity(0, share); sys.argv = [module] + sys.argv[3:]; "
         "runpy.run_module(module, run_name='__main__', alter_sys=True)")


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def core_shares(processes: int, cores: list[int]) -> list[list[int] | None]:
    """Cores of each process: equal contiguous shares when there are at least as many cores as processes
    (the remainder to the last ones), else None (no pinning)."""
    if processes > len(cores):
        return [None] * processes
    per, extra = divmod(len(cores), processes)
    shares, start = [], 0
    for i in range(processes):
        n = per + (1 if i >= processes - extra else 0)
        shares.append(cores[start:start + n])
        start += n
    return shares


def launch(command: list[str], processes: int, *, host: str = "127.0.0.1", port: int | None = None,
           pin: bool = True, grace: float = 10.0, env: dict | None = None, say=print) -> int:
    """Run `command` (a module and its arguments) as `processes` processes; the first failure's status or 0."""
    if processes < 1:
        raise ValueError(f"--processes must be >= 1, got {processes}")
    if not command:
        raise ValueError("no command: python -m train.launch --processes N -- train.pretrain [flags]")
    module, *args = command
    module = module_of(module)  # train.pretrain or pretrain: the package's own module (an install has no train)
    address = f"{host}:{port or free_port(host)}"
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(cpu_count()))
    shares = core_shares(processes, cores) if pin else [None] * processes
    children = []
    for i in range(processes):
        child_env = {**os.environ, **(env or {}), ENV["coordinator"]: address, ENV["num_processes"]: str(processes),
                     ENV["process_id"]: str(i)}
        share = shares[i]
        children.append(subprocess.Popen([sys.executable, "-c", _BOOT, module, repr(share), *args], env=child_env))
        say(f"train.launch: process {i}/{processes} pid {children[-1].pid}"
            f"{f' on cores {share}' if share else ''}, coordinator {address}", flush=True)
    previous = signal.signal(signal.SIGTERM, _terminated) if _main_thread() else None
    try:
        return _wait(children, grace, say)
    except BaseException:  # Ctrl-C or SIGTERM of the launcher: take the processes down with it
        _stop(children, grace)
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _terminated(signum, _frame):
    raise SystemExit(128 + signum)


def _wait(children: list[subprocess.Popen], grace: float, say) -> int:
    while any(c.poll() is None for c in children):
        failed = [c for c in children if c.returncode not in (None, 0)]
        if failed:
            say(f"train.launch: pid {failed[0].pid} exited with status {failed[0].returncode}; stopping the "
                "others", flush=True)
            _stop(children, grace)
            return failed[0].returncode
        time.sleep(0.2)
    return next((c.returncode for c in children if c.returncode), 0)


def _stop(children: list[subprocess.Popen], grace: float) -> None:
    for c in children:
        if c.poll() is None:
            c.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace
    for c in children:
        try:
            c.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.kill()
            c.wait()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog=prog_name("launch"), description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--processes", type=int, default=2, help="processes to start (default: 2)")
    parser.add_argument("--host", default="127.0.0.1", help="the coordinator's address (default: 127.0.0.1)")
    parser.add_argument("--port", type=int, default=None, help="the coordinator's port (default: a free one)")
    parser.add_argument("--no-pin", dest="pin", action="store_false", help="do not pin each process to its cores")
    parser.add_argument("--grace", type=float, default=10.0,
                        help="seconds the others get to stop after one failed, before SIGKILL (default: 10)")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- MODULE [ARGS...], e.g. -- train.pretrain")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    return launch(command, args.processes, host=args.host, port=args.port, pin=args.pin, grace=args.grace)


if __name__ == "__main__":
    from jaxgrasp.errors import run_main  # user errors: one line, exit code 2 (--debug: traceback)

    run_main(main)
