"""Figures people would rather look at than numbers: predicted and true grasps over the input, with the
quality, angle and width maps beside them (the paper's Figure 10 / 11 layout), and loss/accuracy curves.
PNG via matplotlib (Agg)."""

from __future__ import annotations

import pathlib
from typing import Sequence

import numpy as np

from jaxgrasp.grasp import Grasp


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _display_image(image: np.ndarray) -> tuple[np.ndarray, str | None]:
    """The network input as something to look at: RGB when it has colour channels, else depth in grey."""
    image = np.asarray(image, np.float32)
    if image.ndim == 3 and image.shape[-1] >= 3:
        rgb = image[..., -3:]
        lo, hi = float(rgb.min()), float(rgb.max())
        return (rgb - lo) / max(hi - lo, 1e-6), None
    return image.reshape(image.shape[:2]), "gray"


def _draw(ax, rectangles, colour: str, width: float, label: str | None = None) -> None:
    for k, rect in enumerate(np.asarray(rectangles, np.float64).reshape(-1, 4, 2)):
        closed = np.vstack([rect, rect[:1]])
        ax.plot(closed[:, 0], closed[:, 1], color=colour, linewidth=width, label=label if k == 0 else None)
        ax.plot(rect[:2, 0], rect[:2, 1], color=colour, linewidth=width * 2)  # the opening edge, thicker


def prediction_figure(rows: Sequence[dict], path: str | pathlib.Path, *, title: str = "") -> pathlib.Path:
    """One row per sample: input with true (green) and predicted (red, best first) grasps, then quality,
    angle and width maps. Each row dict: image (H, W, C), truths (N, 4, 2), grasps [Grasp], maps {quality,
    angle, width} as (H, W) arrays, and an optional caption."""
    plt = _plt()
    n = len(rows)
    fig, axes = plt.subplots(n, 4, figsize=(12, 3 * n), squeeze=False)
    for r, row in enumerate(rows):
        image, cmap = _display_image(row["image"])
        ax = axes[r, 0]
        ax.imshow(image, cmap=cmap)
        _draw(ax, row["truths"], "lime", 0.8, "truth")
        grasps: Sequence[Grasp] = row["grasps"]
        if grasps:
            _draw(ax, np.stack([g.to_rectangle() for g in grasps[1:]]) if len(grasps) > 1 else [], "orange", 0.8)
            _draw(ax, grasps[0].to_rectangle(), "red", 1.2, "top-1")
        ax.set_title(row.get("caption", ""), fontsize=8)
        for c, (key, cmap_name, vrange) in enumerate(
                (("quality", "jet", (0, 1)), ("angle", "hsv", (-np.pi / 2, np.pi / 2)), ("width", "jet", None)), 1):
            m = np.asarray(row["maps"][key])
            im = axes[r, c].imshow(m, cmap=cmap_name, vmin=None if vrange is None else vrange[0],
                                   vmax=None if vrange is None else vrange[1])
            axes[r, c].set_title(key + (" (px)" if key == "width" else ""), fontsize=8)
            fig.colorbar(im, ax=axes[r, c], fraction=0.046, pad=0.04)
        for ax in axes[r]:
            ax.set_xticks([]), ax.set_yticks([])
    return _save(fig, path, title=title, dpi=90)


def _save(fig, path, *, title: str, dpi: int) -> pathlib.Path:
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    _plt().close(fig)
    return path


def plot_curves(rows: list[dict], path: pathlib.Path, *, title: str = "") -> pathlib.Path:
    """Loss (train, validation) and validation accuracy per epoch, side by side."""
    plt = _plt()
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
    return _save(fig, path, title=title, dpi=100)
