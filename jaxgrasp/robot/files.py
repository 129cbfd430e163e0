"""Reading the robot side's small JSON files (poses, intrinsics, transforms) with errors that name the file."""

from __future__ import annotations

import json
import pathlib
from typing import Any


def read_json_file(path, what: str) -> tuple[pathlib.Path, Any]:
    """(path, parsed JSON); a missing file or bad JSON is one error naming the file and `what` it should be."""
    path = pathlib.Path(path)
    try:
        return path, json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such {what}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
