"""Files that are whole or absent: written under a temporary name of this process and thread, then renamed, so a
reader, a concurrent writer or a kill mid-write never leaves half a file under the real name."""

from __future__ import annotations

import os
import pathlib
import threading
from typing import Callable


def write_atomically(path: str | os.PathLike, write: Callable[[pathlib.Path], object]) -> pathlib.Path:
    """`write(tmp)` writes the content to `tmp` (beside `path`, so the rename stays on one file system)."""
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
