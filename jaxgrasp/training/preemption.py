"""Preemption: SIGTERM (what a cluster scheduler or `docker stop` sends) and SIGINT (Ctrl-C) during training.

The handler only sets a flag; the loop looks at it at every step boundary, writes a consistent checkpoint
there (model, optimiser state and the data iterator state of the batches consumed, mid-epoch included),
waits for the write to finish and raises `jaxgrasp.errors.Preempted`, which the command turns into a line
on stderr and exit code 128 + signal (143 for SIGTERM). `--resume` then continues bit for bit. A second
signal while the checkpoint is written restores the default action, so a second Ctrl-C still stops a run
that hangs.

`fault_point(name)` is how the fault tests (tests/test_faults.py) hit a named moment of a real run with a
real signal: JAXGRASP_TEST_FAULT=point:count:SIGNAL sends SIGNAL to the process itself at the count-th
time `name` is passed (points: 'step' (a train step is running), 'save' (a save is being written), 'epoch'
(the start of an epoch, after the previous epoch's save)). Unset, it costs one comparison.
"""

from __future__ import annotations

import os
import signal
import threading

from jaxgrasp.errors import Preempted, signal_name

SIGNALS = (signal.SIGTERM, signal.SIGINT)
FAULT_ENV = "JAXGRASP_TEST_FAULT"


class PreemptionGuard:
    """Context manager: while inside, SIGTERM/SIGINT set `signum` instead of stopping the process."""

    def __init__(self):
        self.signum: int | None = None
        self._previous: dict = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, _frame):
        if self.signum is not None:  # the second signal: the default action from now on
            signal.signal(signum, signal.SIG_DFL)
            return
        self.signum = signum

    def __enter__(self) -> "PreemptionGuard":
        if threading.current_thread() is threading.main_thread():  # signals reach only the main thread
            for s in SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def stop(self, where: str) -> Preempted:
        """The exception to raise once the checkpoint at `where` is written."""
        return Preempted(self.signum, f"{signal_name(self.signum)}: stopped at a step boundary; {where}. "
                                      "Continue with the same command and --resume.")


_counts: dict[str, int] = {}


def fault_point(name: str) -> None:
    """Signal this process at the configured point (see the module docstring); nothing when unset."""
    fault = os.environ.get(FAULT_ENV)
    if not fault:
        return
    point, count, sig = fault.split(":")
    if point != name:
        return
    _counts[name] = _counts.get(name, 0) + 1
    if _counts[name] == int(count):
        os.kill(os.getpid(), getattr(signal, sig))
