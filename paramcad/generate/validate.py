"""Validation during training: noise-prediction error, sample Chamfer and controllability.

``validate`` is what the training loop records every ``val_every`` steps on
the first ``val_parts`` parts of the validation split, with the EMA model:

* ``val_mse``: eps-MSE at 8 fixed timesteps with fixed noise (deterministic,
  comparable across steps), the mean of ``val_mse_t<t>`` over those 8; and
  ``val_mse_t20``, ``val_mse_t300`` (the small-t figures of docs/generate.md,
  not part of the mean);
* ``val_cd_mm``: DDIM (``val_sample_steps`` steps, no correction) samples for
  the parts' full conditions, mean-L2 Chamfer to the part's 2,048-point cloud,
  mm, after centring both (no ICP), x0_hat clamped as in ``generate``;
* ``val_dev_<name>``: mean |g(x) - c| per parameter, g = ``measure_cloud``,
  c = the B-Rep value (controllability, the paper's Table 1 quantity).

``write_curves`` plots the history as a PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import torch

from paramcad.generate.schedulers import DDIMScheduler
from paramcad.spec.params import PARAMETER_NAMES

if TYPE_CHECKING:
    from paramcad.generate.model import Denoiser
    from paramcad.generate.train import TrainConfig, TrainData

__all__ = ["validate", "write_curves"]

_VAL_TIMESTEPS = (10, 50, 100, 200, 400, 600, 800, 990)
_EXTRA_TIMESTEPS = (20, 300)  # reported per t only, so val_mse stays comparable with older runs


@torch.no_grad()
def validate(model: "Denoiser", val: "TrainData", cfg: "TrainConfig", ddim: DDIMScheduler) -> dict[str, Any]:
    from paramcad.generate.generator import CLIP_X0
    from paramcad.generate.sampling import sample
    from paramcad.measure.cloud import measure_cloud
    from paramcad.metrics_torch import chamfer_torch

    model.eval()
    n = min(cfg.val_parts, len(val))
    idx = torch.arange(n)
    scale = cfg.model.coord_scale_mm
    x0 = val.points[idx] / scale
    cond = val.condition(idx)
    g = torch.Generator().manual_seed(12345)
    per_t: dict[int, float] = {}
    for t in _VAL_TIMESTEPS + _EXTRA_TIMESTEPS:
        noise = torch.randn(x0.shape, generator=g)
        tt = torch.full((n,), t, dtype=torch.long)
        eps = model(ddim.add_noise(x0, noise, tt), tt, cond)
        per_t[t] = float(torch.mean((eps - noise) ** 2))
    out: dict[str, Any] = {"val_mse": float(np.mean([per_t[t] for t in _VAL_TIMESTEPS]))}
    out.update({f"val_mse_t{t}": v for t, v in per_t.items()})
    k = min(n, 6)
    s = sample(model, ddim, cond[slice(0, k)], n_points=x0.shape[1], steps=cfg.val_sample_steps,
               correction=False, generator=torch.Generator().manual_seed(777), clip_x0=CLIP_X0)
    pts = s.points_mm
    pts = pts - (pts.min(1).values + pts.max(1).values)[:, None] / 2
    out["val_cd_mm"] = float(chamfer_torch(pts, val.points[:k]).mean())
    gm = measure_cloud(pts)
    dev = (gm.double() - val.params[:k]).abs()
    for j, name in enumerate(PARAMETER_NAMES):
        col = dev[:, j][torch.isfinite(dev[:, j])]
        out[f"val_dev_{name}"] = float(col.mean()) if len(col) else float("nan")
    return out


def write_curves(history: Sequence[dict[str, Any]], path: str | Path) -> Path | None:
    """Loss terms and validation metrics against step, one PNG (None if there is nothing yet)."""
    if not history:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from paramcad.io.atomic import atomic_path

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    train_rows = [h for h in history if "loss" in h]
    val_rows = [h for h in history if "val_mse" in h]
    for key in ("loss", "mse", "cons"):
        rows = [h for h in train_rows if key in h]
        if rows:
            axes[0].plot([h["step"] for h in rows], [h[key] for h in rows], label=key)
    rows = [h for h in train_rows if "cd" in h]
    if rows:
        axes[0].plot([h["step"] for h in rows], [h["cd"] / 100 for h in rows], label="cd / 100 mm")
    if val_rows:
        axes[0].plot([h["step"] for h in val_rows], [h["val_mse"] for h in val_rows], "o-", label="val mse")
        axes[1].plot([h["step"] for h in val_rows], [h["val_cd_mm"] for h in val_rows], "o-", label="val CD (mm)")
        for name in ("length", "thickness", "local_thickness"):
            axes[1].plot([h["step"] for h in val_rows], [h[f"val_dev_{name}"] for h in val_rows], ".--",
                         label=f"|dev| {name} (mm)")
        for name in ("symmetry", "curvature"):
            axes[2].plot([h["step"] for h in val_rows], [h[f"val_dev_{name}"] for h in val_rows], ".--",
                         label=f"|dev| {name}")
        axes[2].plot([h["step"] for h in val_rows], [h["val_dev_volume"] / 100 for h in val_rows], ".--",
                     label="|dev| volume / 100 cm3")
    axes[0].set_yscale("log")
    for ax, title in zip(axes, ("training loss", "validation (mm)", "validation (other units)")):
        ax.set_title(title)
        ax.set_xlabel("step")
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return path
