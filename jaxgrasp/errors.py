"""What a command-line user sees when something goes wrong: one line (or a few), exit code 2, and the
traceback only with `--debug` (or JAXGRASP_DEBUG=1).

Every `train.*` entry point ends with `run_main(main)`; `main(argv)` itself raises as before, so library and
test callers see the real exceptions. User errors are the exceptions a wrong flag, file or data set raises:
`ValueError` (with its subclasses `CheckpointError`, `TransferError`, `argparse.ArgumentTypeError`), `OSError`
(a missing file, a full disk), `UserError` (too many bad samples, a `--resume` with nothing to resume).
Anything else is a bug and keeps its traceback (exit code 1). `Preempted` (SIGTERM/SIGINT during training,
after the checkpoint was written) exits with 128 + the signal number, the shell's convention: 143 for SIGTERM,
130 for SIGINT.
"""

from __future__ import annotations

import os
import signal
import sys
import traceback

DEBUG_FLAG = "--debug"
DEBUG_ENV = "JAXGRASP_DEBUG"
USAGE_EXIT = 2


class UserError(Exception):
    """An error caused by the input (flags, files, data), reported in one line by `run_main`."""


class Preempted(BaseException):
    """Training stopped on a signal at a step boundary after writing a consistent checkpoint.

    A BaseException like KeyboardInterrupt, so that no `except Exception` swallows it on its way out."""

    def __init__(self, signum: int, message: str):
        super().__init__(message)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


def user_errors() -> tuple[type[BaseException], ...]:
    return (ValueError, OSError, UserError)


def run_main(main, argv: list[str] | None = None) -> None:
    """Run an entry point's `main(argv)` as a command: user errors as one line on stderr and exit code 2,
    `Preempted` as its message and 128 + signal; `--debug` (taken out of argv here, so every command has it)
    or JAXGRASP_DEBUG=1 shows the traceback as well."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = os.environ.get(DEBUG_ENV, "") not in ("", "0")
    if DEBUG_FLAG in argv:
        argv.remove(DEBUG_FLAG)
        debug = True
    try:
        code = main(argv)
    except Preempted as exc:
        print(str(exc), file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except user_errors() as exc:
        if debug:
            traceback.print_exc()
        prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] not in ("", "-c") else "jaxgrasp"
        hint = "" if debug else f"  ({DEBUG_FLAG} or {DEBUG_ENV}=1 shows the traceback)"
        print(f"{prog}: error: {describe(exc)}{hint}", file=sys.stderr)
        raise SystemExit(USAGE_EXIT) from None
    if isinstance(code, int) and not isinstance(code, bool):
        raise SystemExit(code)


def describe(exc: BaseException) -> str:
    """The message of a user error as the user should read it: an OSError names its file and the reason."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, (ValueError, UserError)) else f"{type(exc).__name__}: {text}"
