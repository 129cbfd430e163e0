"""Shared by the robot-side tests (test_ros, test_live, test_robot_pc; imported by name: pytest puts tests/ on
sys.path): one tiny torch export per session and the camera frames the tests stream (the real Cornell
frames of ../shared when present, else synthetic scenes)."""

import atexit
import functools
import math
import os
import pathlib
import shutil
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
REAL = pathlib.Path(os.environ.get("JAXGRASP_SHARED", REPO.parent / "shared")) / "data" / "real"  # as conftest.py

CONFIG = {"use_depth": True, "use_rgb": False, "input_size": 64, "crop_size": 200, "crop": "centre"}
ALL_PEAKS = dict(threshold=-math.inf)  # a random net's quality sits near 0: decode its peaks regardless


@functools.lru_cache(maxsize=None)
def _tiny_checkpoint() -> pathlib.Path:
    from jaxgrasp.checkpoint import save_variables
    from tiny_nets import NETWORK, tiny_variables

    directory = pathlib.Path(tempfile.mkdtemp(prefix="jaxgrasp-robot-"))
    atexit.register(shutil.rmtree, directory, True)
    save_variables(directory / "tiny.ckpt", tiny_variables(), NETWORK, config=CONFIG)
    return directory / "tiny.ckpt"


@functools.lru_cache(maxsize=None)
def tiny_export(fmt: str = "torch") -> pathlib.Path:
    """An export in `fmt` (default torch: safetensors + sidecar) of tests/tiny_nets.py's squeezenet at 64 px
    (200-px crop), the net test_detect exports too (so the XLA cache shares its compile)."""
    from jaxgrasp import export

    return export.export_checkpoint(_tiny_checkpoint(), fmt).path


def camera_frames(count: int = 2):
    """([(depth in metres, rgb)], source): the real Cornell frames pcd0100/pcd0101 when ../shared is there,
    else synthetic scenes."""
    sample = REAL / "cornell" / "01"
    if (sample / "pcd0100d.tiff").is_file():
        from jaxgrasp.data.images import read_depth, read_rgb

        names = ["pcd0100", "pcd0101"][:count]
        return [(read_depth(sample / f"{n}d.tiff"), read_rgb(sample / f"{n}r.png")) for n in names], "real"
    from jaxgrasp.data.synthetic import generate_sample

    return [(s.depth, s.rgb) for s in (generate_sample(seed, 0) for seed in range(count))], "synthetic"


def as_uint16_mm(depth_m) -> np.ndarray:
    """What a 16UC1 depth image of these metres holds: millimetres, holes 0."""
    mm = np.round(np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0) * 1000.0)
    return np.where((mm > 0) & (mm < 65536), mm, 0).astype(np.uint16)
