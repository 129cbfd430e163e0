"""Run logs: metrics per epoch as JSON lines, TensorBoard events with GG-CNN's tags, curves as PNG
(drawn by `jaxgrasp.figures.plot_curves`)."""

from __future__ import annotations

import importlib
import json
import os
import pathlib
import struct
import sys
import uuid

# GG-CNN's TensorBoard tags, so existing dashboards read our runs.
TB_TAGS = {"train_loss": "loss/train_loss", "val_loss": "loss/val_loss", "val_accuracy": "loss/IOU"}


def tensorboardx(module: str = "tensorboardX"):
    """Import tensorboardX (or one of its modules) without torch: its package imports torch when installed,
    only to accept torch tensors, and that costs every training command 1.5 s of start-up."""
    if "torch" in sys.modules or "tensorboardX" in sys.modules:
        return importlib.import_module(module)
    sys.modules["torch"] = None  # `import torch` raises ImportError: tensorboardX takes numpy arrays only
    try:
        return importlib.import_module(module)
    finally:
        del sys.modules["torch"]


class MetricsLog:
    """`writes=False` (the processes other than 0 of a run of several): the rows are kept in memory and read
    back on resume, nothing is written."""

    def __init__(self, log_dir: pathlib.Path, *, resume: bool = False, writes: bool = True):
        self.dir = pathlib.Path(log_dir)
        self.jsonl = self.dir / "metrics.jsonl"
        self.writes = writes
        if writes:
            self.dir.mkdir(parents=True, exist_ok=True)
            if not resume and self.jsonl.exists():
                self.jsonl.unlink()
        self.rows: list[dict] = [json.loads(line) for line in self.jsonl.read_text().splitlines()] \
            if resume and self.jsonl.exists() else []
        self._tb = None  # opened on the first row, after keep_epochs has trimmed what a killed run left

    def keep_epochs(self, epochs: int) -> None:
        """Drop the rows and TensorBoard events after epoch `epochs` (a resumed run's checkpoint epoch): a run
        killed after writing an epoch's row but before its checkpoint was complete trains that epoch again,
        and writes it again."""
        kept = [r for r in self.rows if int(r.get("epoch", 0)) <= epochs]
        if len(kept) != len(self.rows):
            self.rows = kept
            self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in kept))
        if self.writes:
            for path in sorted((self.dir / "tensorboard").glob("events.out.tfevents.*")):
                trim_events(path, epochs)

    @property
    def tensorboard(self):
        if self._tb is None:
            SummaryWriter = tensorboardx().SummaryWriter  # here: keeps tensorboardX out of library imports

            # a unique name: a run resumed within the same second must not overwrite the killed run's file;
            # flush_secs=1: tensorboardX's writer thread otherwise holds events up to 120 s (lost on kill -9)
            self._tb = SummaryWriter(str(self.dir / "tensorboard"), flush_secs=1,
                                     filename_suffix=f".{os.getpid()}.{uuid.uuid4().hex[:8]}")
        return self._tb

    def write(self, row: dict) -> None:
        self.rows.append(row)
        if not self.writes:
            return
        with self.jsonl.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        step = int(row.get("epoch", len(self.rows)))
        for key, value in row.items():
            if isinstance(value, (int, float)) and key != "epoch":
                self.tensorboard.add_scalar(TB_TAGS.get(key, key.replace("_", "/", 1)), value, step)
        self.tensorboard.flush()

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()

    def plot(self, path: pathlib.Path | None = None, title: str = "") -> pathlib.Path:
        if not self.writes:
            return path or self.dir / "curves.png"
        from jaxgrasp.figures import plot_curves  # matplotlib only when a figure is drawn

        return plot_curves(self.rows, path or self.dir / "curves.png", title=title)


def read_events(path: str | os.PathLike) -> list:
    """The Event protos of a TensorBoard event file (TFRecord framing; a record cut short by a kill ends it)."""
    event_pb2 = tensorboardx("tensorboardX.proto.event_pb2")

    data = pathlib.Path(path).read_bytes()
    events, at = [], 0
    while at + 12 <= len(data):
        (length,) = struct.unpack("<Q", data[at:at + 8])
        end = at + 12 + length + 4
        if end > len(data):
            break
        event = event_pb2.Event()
        event.ParseFromString(data[at + 12:at + 12 + length])
        events.append(event)
        at = end
    return events


def trim_events(path: str | os.PathLike, last_step: int) -> int:
    """Rewrite an event file without the summaries of steps after `last_step` (atomically); how many went."""
    RecordWriter = tensorboardx("tensorboardX.record_writer").RecordWriter

    events = read_events(path)
    keep = [e for e in events if not e.HasField("summary") or e.step <= last_step]
    if len(keep) == len(events) and pathlib.Path(path).stat().st_size == sum(
            12 + e.ByteSize() + 4 for e in events):
        return 0
    tmp = pathlib.Path(path).with_name(f".{pathlib.Path(path).name}.{os.getpid()}.tmp")
    writer = RecordWriter(str(tmp))
    for event in keep:
        writer.write(event.SerializeToString())
    writer.close()
    os.replace(tmp, path)
    return len(events) - len(keep)
