"""Run logs: metrics per epoch as JSON lines, TensorBoard events with GG-CNN's tags, curves as PNG."""

from __future__ import annotations

import json
import pathlib

# GG-CNN's TensorBoard tags, so existing dashboards read our runs.
TB_TAGS = {"train_loss": "loss/train_loss", "val_loss": "loss/val_loss", "val_accuracy": "loss/IOU"}


class MetricsLog:
    def __init__(self, log_dir: pathlib.Path, *, resume: bool = False):
        self.dir = pathlib.Path(log_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.jsonl = self.dir / "metrics.jsonl"
        if not resume and self.jsonl.exists():
            self.jsonl.unlink()
        self.rows: list[dict] = [json.loads(line) for line in self.jsonl.read_text().splitlines()] \
            if self.jsonl.exists() else []
        from tensorboardX import SummaryWriter  # light; keeps tensorboardX out of library imports

        self._tb = SummaryWriter(str(self.dir / "tensorboard"))

    def write(self, row: dict) -> None:
        self.rows.append(row)
        with self.jsonl.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        step = int(row.get("epoch", len(self.rows)))
        for key, value in row.items():
            if isinstance(value, (int, float)) and key != "epoch":
                self._tb.add_scalar(TB_TAGS.get(key, key.replace("_", "/", 1)), value, step)
        self._tb.flush()

    def close(self) -> None:
        self._tb.close()

    def plot(self, path: pathlib.Path | None = None, title: str = "") -> pathlib.Path:
        return plot_curves(self.rows, path or self.dir / "curves.png", title=title)


def plot_curves(rows: list[dict], path: pathlib.Path, *, title: str = "") -> pathlib.Path:
    """Loss (train, validation) and validation accuracy per epoch, side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [r["epoch"] for r in rows]
    fig, (ax_loss, ax_acc) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in (("train_loss", "train"), ("val_loss", "validation")):
        if any(key in r for r in rows):
            ax_loss.plot([r["epoch"] for r in rows if key in r], [r[key] for r in rows if key in r],
                         marker="o", label=label)
    ax_loss.set_xlabel("epoch"), ax_loss.set_ylabel("loss"), ax_loss.set_yscale("log"), ax_loss.legend()
    for key in sorted({k for r in rows for k in r if k.startswith("val_") and k.endswith("accuracy")}):
        ax_acc.plot(epochs, [r.get(key, float("nan")) for r in rows], marker="o", label=key[4:])
    ax_acc.set_xlabel("epoch"), ax_acc.set_ylabel("rectangle-metric accuracy"), ax_acc.set_ylim(0, 1)
    ax_acc.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
