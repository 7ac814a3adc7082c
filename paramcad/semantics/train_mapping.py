"""Training of the semantics -> parameters MLP (Formulas 5 and 6).

Data: the dataset's label vectors y (50,) and measured parameters c (6,).
Each step hides a random share of every input vector's labels behind the
category prior (the mapper must also answer for requests in words that name
only a few labels: it then returns the expected parameters of parts carrying
them). Loss, on parameters normalised by ``NORMALISATION`` (c~ = s * c):

    L = ||f(x) - c~||^2  +  lambda * ||clip(f(x), l~, u~) - f(x)||^2

with l~, u~ the normalised bounds of the part's category (Formula 6).
AdamW, fixed seed; the validation split is scored every ``eval_every`` steps.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.spec.labels import LABEL_NAMES
from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES, normalisation_vector
from paramcad.semantics.mapping import MAPPING_KIND, SemanticMapper, _mapper_from, bound_arrays
from paramcad.semantics.weights import save_weights

__all__ = ["MappingTrainConfig", "MappingData", "mapping_data", "train_mapping", "boundary_loss"]


@dataclass(frozen=True)
class MappingTrainConfig:
    """Settings of the mapping training (defaults: the shipped model)."""

    hidden: int = 128
    steps: int = 3000
    batch: int = 128
    lr: float = 2e-3
    weight_decay: float = 1e-4
    boundary_weight: float = 1.0
    hide_max: float = 0.9  # share of labels hidden behind the prior, drawn in [0, hide_max]
    eval_every: int = 100
    seed: int = 0


@dataclass(frozen=True)
class MappingData:
    """labels (n, 50) float, params (n, 6) float (units), categories (n,) str."""

    labels: np.ndarray
    params: np.ndarray
    categories: np.ndarray


def mapping_data(dataset: Any, split: str) -> MappingData:
    """Label vectors, parameters and categories of one split of a dataset."""
    recs = list(dataset.split(split))
    return MappingData(np.stack([r.labels for r in recs]).astype(np.float64),
                       np.stack([r.params for r in recs]).astype(np.float64),
                       np.array([r.category for r in recs]))


def boundary_loss(c: "Any", lower: "Any", upper: "Any") -> "Any":
    """Formula 6: mean over the batch of ||clip(c, l, u) - c||^2 (torch tensors)."""
    import torch

    return ((torch.maximum(torch.minimum(c, upper), lower) - c) ** 2).sum(dim=-1).mean()


def _priors(data: MappingData) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    prior = data.labels.mean(axis=0)
    cats = {c: data.labels[data.categories == c].mean(axis=0) for c in CATEGORIES if (data.categories == c).any()}
    return prior, cats


def train_mapping(train: MappingData, val: MappingData, config: MappingTrainConfig = MappingTrainConfig(),
                  out_dir: str | Path | None = None) -> tuple[SemanticMapper, dict[str, list[float]]]:
    """Train the MLP; returns the mapper and its curves (and saves both if ``out_dir``).

    curves: step, train L2, train boundary loss, val L2 (normalised units),
    val boundary loss, val mean absolute error per parameter (units).
    """
    import torch

    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    scale = normalisation_vector()
    prior, cat_prior = _priors(train)

    def tensors(d: MappingData) -> tuple[Any, Any, Any, Any]:
        pri = np.stack([cat_prior.get(c, prior) for c in d.categories])
        lo = np.stack([bound_arrays(c)[0] for c in d.categories]) * scale
        hi = np.stack([bound_arrays(c)[1] for c in d.categories]) * scale
        f = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
        return f(d.labels), f(d.params * scale), f(pri), (f(lo), f(hi))

    xt, yt, pt, (lot, hit) = tensors(train)
    xv, yv, _, (lov, hiv) = tensors(val)
    dims = [len(LABEL_NAMES), config.hidden, config.hidden, len(PARAMETER_NAMES)]
    layers = [torch.nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:])]
    net = torch.nn.Sequential(layers[0], torch.nn.ReLU(), layers[1], torch.nn.ReLU(), layers[2])
    with torch.no_grad():  # start at the mean parameters
        layers[2].bias.copy_(yt.mean(dim=0))
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=config.steps)
    curves: dict[str, list[float]] = {k: [] for k in ("step", "train_l2", "train_boundary", "val_l2", "val_boundary")}
    curves.update({f"val_mae_{p}": [] for p in PARAMETER_NAMES})
    n = len(xt)
    t0 = time.perf_counter()
    for step in range(1, config.steps + 1):
        idx = torch.as_tensor(rng.integers(0, n, size=config.batch))
        hide = torch.as_tensor(rng.random((config.batch, 1)) * config.hide_max, dtype=torch.float32)
        mask = torch.as_tensor(rng.random((config.batch, len(LABEL_NAMES))), dtype=torch.float32) < hide
        x = torch.where(mask, pt[idx], xt[idx])
        out = net(x)
        l2 = ((out - yt[idx]) ** 2).sum(dim=-1).mean()
        lb = boundary_loss(out, lot[idx], hit[idx])
        loss = l2 + config.boundary_weight * lb
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % config.eval_every == 0 or step == config.steps:
            with torch.no_grad():
                ov = net(xv)
                curves["step"].append(step)
                curves["train_l2"].append(float(l2))
                curves["train_boundary"].append(float(lb))
                curves["val_l2"].append(float(((ov - yv) ** 2).sum(dim=-1).mean()))
                curves["val_boundary"].append(float(boundary_loss(ov, lov, hiv)))
                mae = ((ov - yv).abs().mean(dim=0).numpy() / scale)
                for p, v in zip(PARAMETER_NAMES, mae):
                    curves[f"val_mae_{p}"].append(float(v))
    arrays: dict[str, np.ndarray] = {}
    for i, lay in enumerate(layers):
        arrays[f"layer{i}.weight"] = lay.weight.detach().numpy().copy()
        arrays[f"layer{i}.bias"] = lay.bias.detach().numpy().copy()
    arrays["prior"] = prior
    for c, v in cat_prior.items():
        arrays[f"prior.{c}"] = v
    cfg = {"kind": MAPPING_KIND, "layers": 3, "dims": dims, "categories": sorted(cat_prior),
           "train": asdict(config), "train_parts": int(n), "train_seconds": round(time.perf_counter() - t0, 2),
           "final": {k: v[-1] for k, v in curves.items() if v}}
    mapper = _mapper_from({k: np.asarray(v, dtype=np.float32) for k, v in arrays.items()}, cfg)
    if out_dir is not None:
        save_weights(out_dir, arrays, cfg)
    return mapper, curves


def main(argv: list[str] | None = None) -> int:
    """``python -m paramcad.semantics.train_mapping --data DIR``: train, save weights and curves."""
    import argparse

    import torch

    from paramcad.dataset import load
    from paramcad.semantics.mapping import DEFAULT_MAPPING_DIR
    from paramcad.semantics.plots import plot_curves

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", default=str(DEFAULT_MAPPING_DIR))
    ap.add_argument("--curves", default="out/semantics/mapping_curves.png")
    ap.add_argument("--steps", type=int, default=MappingTrainConfig.steps)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    ds = load(args.data)
    _, curves = train_mapping(mapping_data(ds, "train"), mapping_data(ds, "val"),
                              MappingTrainConfig(steps=args.steps), out_dir=args.out)
    plot_curves(curves["step"], {"train L2": curves["train_l2"], "val L2": curves["val_l2"],
                                 "train boundary (Formula 6)": curves["train_boundary"],
                                 "val boundary": curves["val_boundary"]}, args.curves,
                title="semantics -> parameters mapping", ylabel="loss (normalised units)", log=True)
    print(json.dumps({k: v[-1] for k, v in curves.items()}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
