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


def write_directory_atomically(path: str | os.PathLike, write: Callable[[pathlib.Path], object]) -> pathlib.Path:
    """`write(tmp)` creates the directory `tmp` (beside `path`); it then replaces `path`, whole: an existing
    `path` is moved aside first and removed only once the new one is in place."""
    import shutil
    import tempfile

    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    work = pathlib.Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        write(work / "new")
        if path.exists():
            os.replace(path, work / "old")
        os.replace(work / "new", path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return path
