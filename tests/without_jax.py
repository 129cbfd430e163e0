"""Run Python code in a fresh process where JAX and everything built on it cannot be imported (imported by
name: pytest puts tests/ on sys.path). The robot side must work there: `jaxgrasp.export_runtime`,
`jaxgrasp.detect.GraspDetector.from_export`, `jaxgrasp.frames`.

Every refused import is recorded in `REFUSED` (a list in the child's `__main__`), so that a test also sees an
import that the code under test caught and went on without."""

import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
# The training stack: what the robot install (README "A robot PC without JAX") leaves out.
HIDDEN = ("jax", "jaxlib", "flax", "optax", "orbax", "grain", "chex", "tensorboardX", "matplotlib", "tqdm")
# What an ONNX-only robot PC (`pip install '.[onnxruntime,ros,realsense]'`) leaves out as well.
TORCH = ("torch", "torchvision", "safetensors")


def prelude(hidden) -> str:
    return f"""
import importlib.abc, sys
REFUSED = []

class _Hidden(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in {tuple(hidden)!r}:
            REFUSED.append(name)
            raise ModuleNotFoundError(f"No module named {{name!r}} (hidden by tests/without_jax.py)", name=name)
        return None

sys.meta_path.insert(0, _Hidden())
"""


PRELUDE = prelude(HIDDEN)


def run_without_jax(code: str, timeout: float = 300, hidden=HIDDEN) -> subprocess.CompletedProcess:
    """`python -c PRELUDE + code` from the repository root, with the modules `hidden` (their top-level names)
    refused; stdout and stderr captured as text."""
    return subprocess.run([sys.executable, "-c", prelude(hidden) + code], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout)
