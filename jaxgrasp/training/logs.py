"""Run logs: metrics per epoch as JSON lines, TensorBoard events with GG-CNN's tags, curves as PNG
(drawn by `jaxgrasp.figures.plot_curves`)."""

from __future__ import annotations

import json
import pathlib

# GG-CNN's TensorBoard tags, so existing dashboards read our runs.
TB_TAGS = {"train_loss": "loss/train_loss", "val_loss": "loss/val_loss", "val_accuracy": "loss/IOU"}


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
        self._tb = None
        if writes:
            from tensorboardX import SummaryWriter  # light; keeps tensorboardX out of library imports

            self._tb = SummaryWriter(str(self.dir / "tensorboard"))

    def keep_epochs(self, epochs: int) -> None:
        """Drop the rows after epoch `epochs` (a resumed run's checkpoint epoch): a run killed after writing
        an epoch's row but before its checkpoint was complete trains that epoch again, and writes it again."""
        kept = [r for r in self.rows if int(r.get("epoch", 0)) <= epochs]
        if len(kept) != len(self.rows):
            self.rows = kept
            self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in kept))

    def write(self, row: dict) -> None:
        self.rows.append(row)
        if not self.writes:
            return
        with self.jsonl.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        step = int(row.get("epoch", len(self.rows)))
        for key, value in row.items():
            if isinstance(value, (int, float)) and key != "epoch":
                self._tb.add_scalar(TB_TAGS.get(key, key.replace("_", "/", 1)), value, step)
        self._tb.flush()

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()

    def plot(self, path: pathlib.Path | None = None, title: str = "") -> pathlib.Path:
        if not self.writes:
            return path or self.dir / "curves.png"
        from jaxgrasp.figures import plot_curves  # matplotlib only when a figure is drawn

        return plot_curves(self.rows, path or self.dir / "curves.png", title=title)
