"""A run of several processes on jax.distributed (127.0.0.1 only): 2 processes give what 1 process with 2 host
devices gives, resume after one of them is killed, and a process that cannot reach the coordinator fails fast.

The runs are real processes (`train.launch`, or started by hand as a cluster launcher would), shared by the
tests through one module-scoped fixture; every wait has a hard timeout so that a hang fails, not stalls.
"""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxgrasp.data.synthetic import generate_dataset
from jaxgrasp.training import distributed

REPO = pathlib.Path(__file__).resolve().parents[1]
# seconds for one run of a few tiny steps, start-up and compilation included (about 30 s on an idle 2-core
# machine); a loaded machine can raise it with JAXGRASP_TEST_TIMEOUT
TIMEOUT = int(os.environ.get("JAXGRASP_TEST_TIMEOUT", "420"))
STARTED: list = []  # every process the module starts, killed at its end whatever happened
TINY = ["--network", "squeezenet", "--head", "regression", "--input-size", "64", "--crop-size", "200",
        "--batch-size", "4", "--epochs", "3", "--batches-per-epoch", "3", "--val-batches", "1",
        "--lr-schedule", "constant", "--no-progress", "--seed", "1", "--dataset", "cornell"]


def _env(devices: int) -> dict:
    env = {**os.environ, "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), "PYTHONFAULTHANDLER": "1"}
    for name in (*distributed.ENV.values(), "MASTER_ADDR", "MASTER_PORT", "WORLD_SIZE", "RANK"):
        env.pop(name, None)
    return env


def _start(command: list[str], env: dict, log: pathlib.Path) -> subprocess.Popen:
    process = subprocess.Popen([sys.executable, "-m", *command], env=env, cwd=REPO, stdout=log.open("w"),
                               stderr=subprocess.STDOUT, start_new_session=True)
    STARTED.append(process)
    return process


@pytest.fixture(scope="module", autouse=True)
def _kill_leftovers():
    yield
    for process in STARTED:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)  # its session: train.launch's processes too
            process.wait()


def _finish(process: subprocess.Popen, log: pathlib.Path, *, ok: bool = True) -> str:
    try:
        process.wait(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        pytest.fail(f"{process.args} did not finish in {TIMEOUT} s:\n{log.read_text()[-4000:]}")
    text = log.read_text()
    if ok:
        assert process.returncode == 0, f"{process.args} exited {process.returncode}:\n{text[-4000:]}"
    return text


def _result(outdir: pathlib.Path) -> dict:
    from jaxgrasp.checkpoint import read_checkpoint

    rows = [json.loads(line) for line in (outdir / "cornell.logs" / "metrics.jsonl").read_text().splitlines()]
    checkpoint = read_checkpoint(outdir / "cornell.ckpt", "latest")
    from jaxgrasp.paths import flatten

    return {"rows": rows, "step": checkpoint.step, "variables": flatten(checkpoint.variables)}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """1 process x 2 devices, and 2 processes killed after the first epoch's checkpoint then resumed
    (train.launch --resume). One 2-process run serves both claims: a resumed run equal to the 1-process
    run is equal to an uninterrupted 2-process run too (that one agreed bit for bit when measured)."""
    tmp = tmp_path_factory.mktemp("distributed")
    data = tmp / "data"
    generate_dataset(data, 16, seed=5)
    tiny = [*TINY, "--dataset-path", str(data)]
    # the 1-process run goes on beside the 2-process one: each compiles on one core for most of its time
    one = _start(["train.pretrain", *tiny, "--outdir", str(tmp / "one")], _env(2), tmp / "one.log")

    # killed: the two processes started by hand, as a cluster launcher does; process 1 is killed once the
    # first epoch's checkpoint is complete (orbax renames a step's directory into place when it is)
    port = str(_free_port())
    killed = [_start(["train.pretrain", *tiny, "--outdir", str(tmp / "killed"), "--coordinator", f"127.0.0.1:{port}",
                      "--num-processes", "2", "--process-id", str(i)], _env(1), tmp / f"killed{i}.log")
              for i in range(2)]
    first = tmp / "killed" / "cornell.ckpt" / "3"
    deadline = time.monotonic() + TIMEOUT
    while not first.is_dir() and time.monotonic() < deadline and all(p.poll() is None for p in killed):
        time.sleep(0.05)
    assert first.is_dir(), "no first checkpoint: " + (tmp / "killed0.log").read_text()[-4000:]
    killed[1].send_signal(signal.SIGKILL)
    killed[0].send_signal(signal.SIGKILL)  # what train.launch or the cluster does with the survivor
    for p in killed:
        p.wait(timeout=60)
    steps_at_kill = sorted(int(d.name) for d in first.parent.iterdir() if d.name.isdigit())
    resumed = _start(["train.launch", "--no-pin", "--processes", "2", "--", "train.pretrain", *tiny, "--outdir",
                      str(tmp / "killed"), "--resume"], _env(1), tmp / "resumed.log")
    resumed_log = _finish(resumed, tmp / "resumed.log")
    _finish(one, tmp / "one.log")
    return {"one": _result(tmp / "one"), "resumed": _result(tmp / "killed"), "resumed_log": resumed_log,
            "steps_at_kill": steps_at_kill, "tmp": tmp}


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _max_diffs(a: dict, b: dict) -> tuple[float, float]:
    keys = ("train_loss", "val_loss")
    losses = max(abs(ra[k] - rb[k]) for ra, rb in zip(a["rows"], b["rows"]) for k in keys)
    assert a["variables"].keys() == b["variables"].keys()
    params = max(float(np.max(np.abs(np.asarray(a["variables"][k]) - np.asarray(b["variables"][k]))))
                 for k in a["variables"])
    return losses, params


def test_two_processes_equal_one_process_with_two_devices(runs):
    one, two = runs["one"], runs["resumed"]
    assert [r["epoch"] for r in two["rows"]] == [1, 2, 3] and one["step"] == two["step"] == 9
    losses, params = _max_diffs(one, two)
    print(f"2 processes vs 1 process x 2 devices: max |diff| losses {losses:.3g}, variables {params:.3g}")
    assert losses == 0.0 and params == 0.0  # as measured: the same reductions in the same order, bit for bit
    assert "process 1/2" in runs["resumed_log"] and "2 device(s) in 2 processes" in runs["resumed_log"]
    assert runs["resumed_log"].count("epoch 3/3: train loss") == 1  # only process 0 prints
    logs = runs["tmp"] / "killed" / "cornell.logs"
    assert (logs / "curves.png").is_file() and (logs / "split.json").is_file()


def test_two_processes_resume_after_one_is_killed(runs):
    assert runs["steps_at_kill"][-1] < 9, f"the run finished before the kill: {runs['steps_at_kill']}"
    assert "resumed " in runs["resumed_log"] and " at step " in runs["resumed_log"]
    resumed = runs["resumed"]
    assert resumed["step"] == 9 and [r["epoch"] for r in resumed["rows"]] == [1, 2, 3]  # one row per epoch


def test_unreachable_coordinator_fails_fast_with_a_clear_error(tmp_path):
    """`train.pretrain` as a cluster starts it, timed from the command's start to its exit with the libraries
    already imported (an import takes 2-50 s, however loaded the machine is): the 3 s --init-timeout, then a
    one-line error, within 30 s; jax.distributed's own wait (minutes) or an ignored timeout would be slower."""
    port = _free_port()  # nobody listens there
    argv = ["train.pretrain", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "1",
            "--init-timeout", "3", "--outdir", str(tmp_path)]
    code = f"""
import runpy, sys, time
import jax, jaxgrasp.commands.pretrain, jaxgrasp.training.distributed, jaxgrasp.training.loop
sys.argv = {argv!r}
start = time.monotonic()
try:
    runpy.run_module("train.pretrain", run_name="__main__", alter_sys=True)
finally:
    print(f"command seconds: {{time.monotonic() - start:.3f}}", file=sys.stderr)
"""
    out = subprocess.run([sys.executable, "-c", code], env=_env(1), cwd=REPO, capture_output=True, text=True,
                         timeout=min(TIMEOUT, 180))
    assert out.returncode == 2, out.stderr[-3000:]
    assert f"could not reach the coordinator at 127.0.0.1:{port} within 3 s" in out.stderr, out.stderr[-3000:]
    assert "Traceback" not in out.stderr
    seconds = float(out.stderr.rsplit("command seconds: ", 1)[1])
    assert 3.0 <= seconds < 30.0, f"{seconds:.1f} s from the command's start to the error"


def test_process_group_from_flags_and_environment():
    assert distributed.group_from(None, {}) is None
    torchrun = {"MASTER_ADDR": "node0", "MASTER_PORT": "1234", "WORLD_SIZE": "4", "RANK": "2"}
    assert distributed.group_from(None, torchrun) == distributed.ProcessGroup("node0:1234", 4, 2)
    ours = {"JAXGRASP_COORDINATOR": "h:1", "JAXGRASP_NUM_PROCESSES": "2", "JAXGRASP_PROCESS_ID": "1"}
    assert distributed.group_from(None, ours).process_id == 1
    assert distributed.group_from(None, {"SLURM_JOB_ID": "7", "SLURM_NTASKS": "8"}).auto
    assert distributed.group_from(None, {"SLURM_JOB_ID": "7", "SLURM_NTASKS": "1"}) is None
    with pytest.raises(ValueError, match="process id 3"):
        distributed.group_from(None, {**ours, "JAXGRASP_PROCESS_ID": "3"})
