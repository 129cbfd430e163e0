"""Shared fixtures: where the real samples live, and a skip when they are absent (a failure under CI=true:
tests/needs.py)."""

import os
import pathlib

import pytest
from needs import absent

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED = pathlib.Path(os.environ.get("JAXGRASP_SHARED", REPO.parent / "shared"))
REAL = SHARED / "data" / "real"
WEIGHTS = SHARED / "weights" / "squeezenet_cornell_epoch_44_iou_0.81_statedict.pt"


@pytest.fixture(scope="session")
def real_data() -> pathlib.Path:
    """Folder of real Cornell/Jacquard/crop samples; skips the test when ../shared is absent."""
    if not REAL.is_dir():
        absent(f"real samples not found at {REAL} (set JAXGRASP_SHARED or clone beside shared/)")
    return REAL


@pytest.fixture(scope="session")
def authors_weights() -> pathlib.Path:
    """The authors' published SqueezeNet state_dict; skips when absent."""
    if not WEIGHTS.is_file():
        absent(f"authors' weights not found at {WEIGHTS}")
    return WEIGHTS


@pytest.fixture(autouse=True)
def _retrace_for_mutation_stats():
    """mutmut's stats run (benchmarks/mutation.py) maps each test to the functions it calls, in one process: a
    jitted function is traced (called) by the first test only, so the tests after it would not be counted as
    reaching it, and the mutants they kill would pass as survivors. Retracing for each test counts them."""
    if os.environ.get("MUTANT_UNDER_TEST") == "stats":
        import jax

        jax.clear_caches()
    yield


# The files whose tests take minutes, longest first: run first, so that the test workers (`-n 2 --dist
# loadfile`, the README's command) share them out and the many short files fill in around them.
LONG_FILES = ("test_benchmarks.py", "test_faults.py", "test_pretrained.py", "test_training.py", "test_distributed.py",
              "test_models.py", "test_ensemble.py", "test_paper.py", "test_docs.py", "test_finetune.py",
              "test_torch_conversion.py", "test_pretrained_exports.py", "test_learning_curve.py",
              "test_device_decode.py", "test_detect.py", "test_export.py", "test_transfer.py",
              "test_evaluate_outputs.py", "test_pipeline.py")  # then the files of seconds: a short tail


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FILES)))  # stable: in-file order kept


def pytest_configure(config):
    """Share compiled XLA programs between the many tiny runs of one session (they compile the same nets):
    through the environment, the test workers (pytest-xdist) and every process a test starts (commands,
    benchmarks, notebook kernels) use the one cache too."""
    import tempfile

    import jax

    cache = os.environ.get("JAXGRASP_TEST_XLA_CACHE") or tempfile.mkdtemp(prefix="jaxgrasp-xla-")
    os.environ["JAXGRASP_TEST_XLA_CACHE"] = cache
    settings = {"jax_compilation_cache_dir": cache, "jax_persistent_cache_min_compile_time_secs": 0,
                "jax_persistent_cache_min_entry_size_bytes": 0}
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ.setdefault(name.upper(), str(value))
