"""TensorBoard events after kill -9 and --resume (issue 30, the note of issue 18): the resumed run trains the
epochs after its checkpoint again, and the event files then hold each epoch once, with the resumed run's
values, as metrics.jsonl does."""

import collections
import signal
import subprocess
import sys

import pytest

pytest.importorskip("tensorboardX")

from jaxgrasp.training.logs import MetricsLog, read_events  # noqa: E402


def _scalars(log_dir) -> dict:
    """(tag, step) -> [values] over every event file of the run, in file order."""
    seen = collections.defaultdict(list)
    for path in sorted((log_dir / "tensorboard").glob("events.out.tfevents.*")):
        for event in read_events(path):
            for value in event.summary.value:
                seen[(value.tag, event.step)].append(round(value.simple_value, 6))
    return dict(seen)


def test_a_resumed_run_writes_each_epoch_once(tmp_path):
    # epoch 3's row is written, then the run is killed (-9) before its checkpoint is complete
    code = f"""
import os, signal, time
from jaxgrasp.training.logs import MetricsLog
log = MetricsLog(__import__("pathlib").Path({str(tmp_path)!r}))
for epoch in (1, 2, 3):
    log.write({{"epoch": epoch, "train_loss": 1.0 / epoch, "val_accuracy": 0.1 * epoch}})
time.sleep(3.0)  # tensorboardX's thread writes within a second (flush_secs=1), as in a real run's epoch
os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    (events,) = (tmp_path / "tensorboard").glob("events.out.tfevents.*")
    assert {e.step for e in read_events(events) if e.HasField("summary")} == {1, 2, 3}
    with events.open("ab") as f:  # and a record cut in the middle
        f.write(b"\x20\x00\x00\x00\x00\x00\x00\x00\x01\x02")
    resumed = MetricsLog(tmp_path, resume=True)  # restores the checkpoint of epoch 2, trains epoch 3 again
    resumed.keep_epochs(2)
    resumed.write({"epoch": 3, "train_loss": 0.3, "val_accuracy": 0.35})
    resumed.close()
    scalars = _scalars(tmp_path)
    assert scalars == {("loss/train_loss", 1): [1.0], ("loss/train_loss", 2): [0.5], ("loss/train_loss", 3): [0.3],
                       ("loss/IOU", 1): [0.1], ("loss/IOU", 2): [0.2], ("loss/IOU", 3): [0.35]}
    assert [r["epoch"] for r in resumed.rows] == [1, 2, 3]


def test_a_clean_resume_leaves_the_event_files_as_they_are(tmp_path):
    log = MetricsLog(tmp_path)
    log.write({"epoch": 1, "train_loss": 0.5})
    log.close()
    before = {p: p.read_bytes() for p in (tmp_path / "tensorboard").iterdir()}
    MetricsLog(tmp_path, resume=True).keep_epochs(1)
    assert {p: p.read_bytes() for p in (tmp_path / "tensorboard").iterdir()} == before
