"""A calibrated grasp quality: a monotone map from a model's top-grasp quality to the probability that the
grasp is right by the rectangle metric, so that a robot's quality threshold means what it says.

The map is an isotonic regression (scipy's pool-adjacent-violators) of "the top-1 grasp was right" on its
raw quality, fitted on held-out crops, stored as knots and applied by linear interpolation between them
(as scikit-learn's IsotonicRegression predicts). A monotone map of the decoded quality, not a temperature on
the class logits, because it keeps the ranking of the peaks (the model's accuracy is unchanged), applies to
every runtime (JAX, the exports) after decoding, and a threshold on it is a threshold on the raw quality.

How well a quality is calibrated is the expected calibration error: the qualities in `bins` equal-width bins,
the gap between each bin's mean quality and its fraction right, weighted by the bin's share of the images.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np


class CalibrationError(ValueError):
    """Knots that do not form a monotone map, or too little data to fit one."""


@dataclasses.dataclass(frozen=True)
class QualityCalibration:
    """Raw quality -> probability of being right: knots `raw` (increasing) and `prob` (non-decreasing, in
    [0, 1]); below the first knot the first probability, above the last the last."""

    raw: tuple[float, ...]
    prob: tuple[float, ...]
    fitted_on: str = ""

    def __post_init__(self):
        raw, prob = np.asarray(self.raw, np.float64), np.asarray(self.prob, np.float64)
        if raw.ndim != 1 or raw.shape != prob.shape or raw.size < 1:
            raise CalibrationError(f"calibration knots: raw and prob must be equal-length lists, got {raw.shape} "
                                   f"and {prob.shape}")
        if np.any(np.diff(raw) <= 0) or np.any(np.diff(prob) < 0):
            raise CalibrationError("calibration knots: raw must increase and prob must not decrease")
        if prob.min() < 0 or prob.max() > 1:
            raise CalibrationError(f"calibration knots: prob must lie in [0, 1], got {prob.min()}..{prob.max()}")

    def __call__(self, quality):
        """The calibrated probability of `quality` (a float or an array)."""
        out = np.interp(np.asarray(quality, np.float64), self.raw, self.prob)
        return float(out) if np.ndim(out) == 0 else out

    def raw_threshold(self, probability: float) -> float:
        """The smallest raw quality whose calibrated probability is at least `probability` (inf when none is):
        the decoder's floor that a calibrated threshold stands for."""
        raw, prob = np.asarray(self.raw), np.asarray(self.prob)
        if probability <= prob[0]:
            return -np.inf
        if probability > prob[-1]:
            return np.inf
        i = int(np.argmax(prob >= probability))  # first knot at or above; the segment before it crosses
        if prob[i] == prob[i - 1]:
            return float(raw[i])
        return float(raw[i - 1] + (probability - prob[i - 1]) * (raw[i] - raw[i - 1]) / (prob[i] - prob[i - 1]))

    def to_dict(self) -> dict:
        return {"method": "isotonic", "raw": [float(v) for v in self.raw], "prob": [float(v) for v in self.prob],
                "fitted_on": self.fitted_on}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "QualityCalibration":
        if data.get("method", "isotonic") != "isotonic":
            raise CalibrationError(f"calibration method {data.get('method')!r}: only isotonic is known")
        return cls(raw=tuple(float(v) for v in data["raw"]), prob=tuple(float(v) for v in data["prob"]),
                   fitted_on=str(data.get("fitted_on", "")))


def fit_isotonic(quality: Sequence[float], correct: Sequence[bool], fitted_on: str = "") -> QualityCalibration:
    """The isotonic map of `correct` on `quality` (ties pooled first), as knots at both ends of each block."""
    from scipy.optimize import isotonic_regression

    q = np.asarray(quality, np.float64)
    y = np.asarray(correct, np.float64)
    if q.shape != y.shape or q.size < 2 or not np.all(np.isfinite(q)):
        raise CalibrationError(f"fit_isotonic: need at least 2 finite qualities with one outcome each, got "
                               f"{q.shape} and {y.shape}")
    values, inverse, counts = np.unique(q, return_inverse=True, return_counts=True)
    means = np.bincount(inverse, weights=y) / counts
    fitted = isotonic_regression(means, weights=counts, increasing=True).x
    raw, prob = [], []
    for start in np.flatnonzero(np.r_[True, np.diff(fitted) != 0]):  # one block per run of equal fitted values
        end = start
        while end + 1 < len(fitted) and fitted[end + 1] == fitted[start]:
            end += 1
        for i in sorted({start, end}):
            raw.append(float(values[i]))
            prob.append(float(fitted[start]))
    return QualityCalibration(raw=tuple(raw), prob=tuple(prob), fitted_on=fitted_on)


def reliability(quality: Sequence[float], correct: Sequence[bool], bins: int = 10) -> dict:
    """Per equal-width bin of [0, 1]: count, mean quality, fraction right; and the expected calibration error."""
    q = np.clip(np.asarray(quality, np.float64), 0.0, 1.0)
    y = np.asarray(correct, np.float64)
    which = np.minimum((q * bins).astype(int), bins - 1)
    count = np.bincount(which, minlength=bins)
    mean_q = np.bincount(which, weights=q, minlength=bins) / np.maximum(count, 1)
    right = np.bincount(which, weights=y, minlength=bins) / np.maximum(count, 1)
    ece = float(np.sum(count * np.abs(mean_q - right)) / max(q.size, 1))
    return {"bins": bins, "count": count.tolist(), "mean_quality": mean_q.tolist(), "fraction_right": right.tolist(),
            "ece": ece, "images": int(q.size), "accuracy": float(y.mean()) if y.size else float("nan")}


def reliability_figure(panels: Sequence[tuple[str, dict]], out, title: str = ""):
    """A PNG of reliability diagrams side by side: per bin, a bar of its fraction right and a dot at its mean
    quality; its image count over the bar. On the diagonal a quality is calibrated."""
    import matplotlib

    matplotlib.use("Agg")
    import pathlib

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.2), squeeze=False)
    for ax, (name, rel) in zip(axes[0], panels):
        bins = rel["bins"]
        edges = np.linspace(0, 1, bins + 1)
        count = np.asarray(rel["count"])
        shown = count > 0
        ax.bar(edges[:-1][shown], np.asarray(rel["fraction_right"])[shown], width=1 / bins, align="edge",
               edgecolor="k", color="tab:blue", alpha=0.7, label="fraction right")
        ax.plot(np.asarray(rel["mean_quality"])[shown], np.asarray(rel["fraction_right"])[shown], "o",
                color="tab:red", ms=4, label="(bin's mean quality, fraction right)")
        ax.plot([0, 1], [0, 1], "--", color="grey", lw=1)
        for left, n, r in zip(edges[:-1][shown], count[shown], np.asarray(rel["fraction_right"])[shown]):
            ax.text(left + 0.5 / bins, min(r + 0.02, 0.95), str(int(n)), ha="center", fontsize=7)
        ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="top-1 grasp quality", ylabel="fraction right (rectangle metric)",
               title=f"{name}\nECE {rel['ece']:.3f}, {rel['images']} images")
        ax.legend(loc="upper left", fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    return out
