"""PNG figures of the semantics stage (matplotlib, headless): curves, confusion, histograms, Figure 2b."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from paramcad.io.atomic import atomic_path

__all__ = ["plot_curves", "plot_confusion", "plot_histogram", "plot_score_vs_parameter"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, plt, path: str | Path) -> Path:
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def plot_curves(x: Sequence[float], series: Mapping[str, Sequence[float]], path: str | Path, title: str = "",
                xlabel: str = "step", ylabel: str = "", log: bool = False) -> Path:
    """Training curves: one line per series over x."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, ys in series.items():
        ax.plot(list(x)[: len(ys)], ys, label=name)
    if log:
        ax.set_yscale("log")
    ax.set(title=title, xlabel=xlabel, ylabel=ylabel)
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, plt, path)


def plot_confusion(matrix: np.ndarray, names: Sequence[str], path: str | Path, title: str = "") -> Path:
    """Label confusion matrix (rows true, columns predicted), rows normalised (paper Figure 2a)."""
    plt = _plt()
    m = np.asarray(matrix, dtype=np.float64)
    rows = m / np.maximum(m.sum(axis=1, keepdims=True), 1e-12)
    fig, ax = plt.subplots(figsize=(12, 11))
    im = ax.imshow(rows, cmap="gray_r", vmin=0, vmax=1)
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=6)
    ax.set_yticks(range(len(names)), names, fontsize=6)
    ax.set(title=title, xlabel="predicted label", ylabel="true label")
    fig.colorbar(im, ax=ax, fraction=0.04)
    return _save(fig, plt, path)


def plot_histogram(values: Mapping[str, Sequence[float]], path: str | Path, title: str = "",
                   xlabel: str = "", bins: int = 20, range_: tuple[float, float] = (0.0, 1.0)) -> Path:
    """Overlaid histograms (paper Figure 7b)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, v in values.items():
        ax.hist(np.asarray(v), bins=bins, range=range_, alpha=0.6, label=f"{name} (mean {np.mean(v):.3f})")
    ax.set(title=title, xlabel=xlabel, ylabel="parts")
    ax.legend()
    return _save(fig, plt, path)


def plot_score_vs_parameter(panels: Sequence[dict], path: str | Path, title: str = "") -> Path:
    """Figure 2b: semantic score (x) against the mapped parameter (y), scatter plus curve.

    panels : dicts with "label", "parameter", "unit", "scatter_x", "scatter_y"
    (parts: classifier probability, measured value) and "curve_x", "curve_y"
    (the mapping swept over the score).
    """
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), squeeze=False)
    for ax, p in zip(axes[0], panels):
        ax.scatter(p["scatter_x"], p["scatter_y"], s=8, alpha=0.5, label="test parts (measured)")
        ax.plot(p["curve_x"], p["curve_y"], color="C3", lw=2, label="mapping")
        ax.set(xlabel=f"score: {p['label']}", ylabel=f"{p['parameter']} ({p['unit']})" if p["unit"] else p["parameter"])
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title)
    return _save(fig, plt, path)
