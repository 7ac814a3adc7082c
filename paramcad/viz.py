"""PNG previews with matplotlib (headless Agg backend): clouds, meshes, tables."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from paramcad.io.atomic import atomic_path

__all__ = ["plot_points", "plot_mesh", "plot_bars", "plot_deviation"]


def _figure(n_views: int = 3, width: float = 4.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(width * n_views, width))
    return fig, plt


def _equal_axes(ax, pts: np.ndarray) -> None:
    lo, hi = pts.min(0), pts.max(0)
    c, r = (lo + hi) / 2, float((hi - lo).max()) / 2 or 1.0
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")


_VIEWS = ((25, -60), (90, -90), (0, 0))


def plot_points(points: np.ndarray, path: str | Path, title: str = "", values: np.ndarray | None = None) -> Path:
    """Three views of a point cloud; ``values`` (n,) colours the points.

    points : (n, 3) float, mm.
    """
    pts = np.asarray(points, dtype=float)
    fig, plt = _figure()
    c = pts[:, 2] if values is None else np.asarray(values, dtype=float)
    for k, (elev, azim) in enumerate(_VIEWS):
        ax = fig.add_subplot(1, len(_VIEWS), k + 1, projection="3d")
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], c=c, s=1.5, cmap="viridis", linewidths=0)
        ax.view_init(elev=elev, azim=azim)
        _equal_axes(ax, pts)
    if title:
        fig.suptitle(title)
    return _save(fig, plt, path)


def plot_mesh(vertices: np.ndarray, faces: np.ndarray, path: str | Path, title: str = "",
              face_values: np.ndarray | None = None, value_label: str = "") -> Path:
    """Three shaded views of a triangle mesh; ``face_values`` (F,) adds a colour map.

    vertices : (V, 3) float, mm. faces : (F, 3) int.
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    tris = v[f]
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    shade = 0.35 + 0.65 * np.clip(n @ np.array([0.3, -0.4, 0.85]) / np.linalg.norm([0.3, -0.4, 0.85]), 0, 1)
    fig, plt = _figure()
    import matplotlib.cm as cm
    import matplotlib.colors as mcolors

    if face_values is not None:
        vals = np.asarray(face_values, dtype=float)
        norm = mcolors.Normalize(vmin=float(np.nanmin(vals)), vmax=float(np.nanmax(vals)) or 1.0)
        colors = cm.viridis(norm(vals))
    else:
        colors = np.tile(np.array([[0.55, 0.62, 0.75, 1.0]]), (len(f), 1))
    colors[:, :3] *= shade[:, None]
    for k, (elev, azim) in enumerate(_VIEWS):
        ax = fig.add_subplot(1, len(_VIEWS), k + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolors="none"))
        ax.view_init(elev=elev, azim=azim)
        _equal_axes(ax, v)
    if face_values is not None:
        sm = cm.ScalarMappable(norm=norm, cmap="viridis")
        fig.colorbar(sm, ax=fig.axes, shrink=0.7, label=value_label)
    if title:
        fig.suptitle(title)
    return _save(fig, plt, path)


def plot_bars(names: Sequence[str], values: Sequence[float], path: str | Path, title: str = "", ylabel: str = "") -> Path:
    """Horizontal bar chart (e.g. the label frequency table)."""
    fig, plt = _figure(1, width=max(6.0, 0.18 * len(names)))
    ax = fig.add_subplot(1, 1, 1)
    y = np.arange(len(names))
    ax.barh(y, values, color="#4c72b0")
    ax.set_yticks(y, labels=list(names), fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(ylabel)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, plt, path)


def _save(fig, plt, path: str | Path) -> Path:
    target = Path(path)
    with atomic_path(target, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return target


def plot_deviation(vertices: np.ndarray, faces: np.ndarray, deviation: np.ndarray, path: str | Path,
                   tolerance: float | None = None, title: str = "") -> Path:
    """Deviation colour map on a mesh: three views, faces coloured by the largest
    deviation at their vertices, and a histogram with the tolerance marked.

    vertices : (V, 3) float, mm. faces : (F, 3) int. deviation : (V,) float, mm
    (e.g. B-Rep to mesh per vertex). tolerance : mm, drawn on the histogram and
    used as the top of the colour scale (values above it saturate).
    """
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    d = np.asarray(deviation, dtype=float)
    if d.shape != (len(v),):
        raise ValueError(f"deviation: expected shape ({len(v)},), got {d.shape}")
    import matplotlib.cm as cm
    import matplotlib.colors as mcolors

    top = float(tolerance) if tolerance else float(np.nanmax(d)) or 1.0
    norm = mcolors.Normalize(vmin=0.0, vmax=top)
    colors = cm.plasma(norm(d[f].max(axis=1)))
    fig, plt = _figure(4)
    tris = v[f]
    for k, (elev, azim) in enumerate(_VIEWS):
        ax = fig.add_subplot(1, 4, k + 1, projection="3d")
        ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolors="none"))
        ax.view_init(elev=elev, azim=azim)
        _equal_axes(ax, v)
    ax = fig.add_subplot(1, 4, 4)
    ax.hist(d, bins=40, color="#4c72b0")
    if tolerance:
        ax.axvline(float(tolerance), color="#c44e52", linestyle="--", label=f"tolerance {tolerance:g} mm")
        ax.legend(fontsize=7)
    ax.set_xlabel("deviation (mm)")
    ax.set_ylabel("mesh vertices")
    ax.set_yscale("log")
    fig.colorbar(cm.ScalarMappable(norm=norm, cmap="plasma"), ax=fig.axes[:3], shrink=0.7, label="deviation (mm)")
    if title:
        fig.suptitle(f"{title} (max {np.nanmax(d):.4f} mm)")
    return _save(fig, plt, path)
