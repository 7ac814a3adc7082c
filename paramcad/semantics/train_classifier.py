"""Training of the label classifier (Formula 4) on the dataset's train split.

Steps: (1) the structured geometric vector of every part, computed once from
its 2,048 points and cached (``feature_table``); (2) each step draws a batch of
parts and, as augmentation, a random ``points``-point subset of each part's
dense cloud (16,384 points) with a small jitter; (3) BCE over the 50 labels,
AdamW, cosine learning rate, fixed seed; (4) every ``eval_every`` steps the
validation split (its 2,048-point clouds, a fixed subset) gives loss and
accuracy, and the best state is kept; (5) the training state (model, AdamW
moments, step, best) is saved as safetensors + JSON every ``save_every``
steps, and a run started with the same ``state_dir`` resumes from it. Batch
``i`` is drawn from ``default_rng((seed, i))`` so a resumed run sees the
batches an uninterrupted one would have seen.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from paramcad.semantics.features import FEATURE_NAMES, FeatureConfig, primitive_features

__all__ = ["feature_table", "ClassifierTrainConfig", "TrainData", "train_data", "train_classifier"]


def feature_table(dataset: Any, cache: str | Path | None = None, config: FeatureConfig = FeatureConfig(),
                  progress: bool = False) -> dict[str, np.ndarray]:
    """Part id -> (len(FEATURE_NAMES),) structured vector for every part of ``dataset``.

    ``cache`` (an .npz) keeps the vectors between runs; it is extended with the
    parts it lacks and ignored if it was made with another FeatureConfig.
    """
    table: dict[str, np.ndarray] = {}
    key = json.dumps({"config": asdict(config), "names": list(FEATURE_NAMES)}, sort_keys=True)
    path = Path(cache) if cache is not None else None
    if path is not None and path.is_file():
        with np.load(path) as z:
            if str(z["key"]) == key:
                table = {str(i): f for i, f in zip(z["ids"], z["features"])}
    todo = [i for i in range(len(dataset)) if dataset.ids[i] not in table]

    def save() -> None:
        if path is not None and table:
            from paramcad.io.atomic import atomic_path

            with atomic_path(path, suffix=".npz") as tmp:
                np.savez(tmp, key=np.array(key), ids=np.array(list(table)), features=np.stack(list(table.values())))

    it: Any = todo
    if progress:
        from tqdm import tqdm

        it = tqdm(todo, desc="primitive features", unit="part")
    for n, i in enumerate(it, 1):
        rec = dataset[i]
        table[rec.id] = primitive_features(rec.points, config)
        if n % 100 == 0:
            save()
    if todo:
        save()
    return table


@dataclass(frozen=True)
class ClassifierTrainConfig:
    """Settings of the classifier training (defaults: the shipped model)."""

    points: int = 1024  # points per cloud per step (random subset of the dense cloud)
    batch: int = 16
    steps: int = 3000  # ~13 min at ~3.7 steps/s on one (shared) CPU thread
    max_minutes: float = 13.0  # wall-time budget of the step loop; stops early when spent
    lr: float = 2e-3
    weight_decay: float = 1e-4
    jitter: float = 0.002  # Gaussian jitter, share of the bounding diagonal
    eval_every: int = 100
    save_every: int = 100
    seed: int = 0


@dataclass(frozen=True)
class TrainData:
    """clouds (n, m, 3) float32 mm (m >= points), features (n, F), labels (n, 50), ids."""

    clouds: np.ndarray
    features: np.ndarray
    labels: np.ndarray
    ids: tuple[str, ...]


def train_data(dataset: Any, split: str, table: dict[str, np.ndarray], key: str = "dense") -> TrainData:
    """Clouds (``key``: "dense" or "points"), structured vectors and labels of one split."""
    recs = list(dataset.split(split))
    return TrainData(np.stack([getattr(r, key) for r in recs]).astype(np.float32),
                     np.stack([table[r.id] for r in recs]).astype(np.float32),
                     np.stack([r.labels for r in recs]).astype(np.float32), tuple(r.id for r in recs))


def _subsets(clouds: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(B, n, 3): a random n-point subset of every cloud."""
    m = clouds.shape[1]
    idx = np.argsort(rng.random((len(clouds), m)), axis=1)[:, :n]
    return np.take_along_axis(clouds, idx[..., None], axis=1)


def _state_arrays(model: Any, opt: Any) -> dict[str, np.ndarray]:
    arrays = {f"model.{k}": v.detach().numpy().copy() for k, v in model.state_dict().items()}
    for i, p in enumerate(model.parameters()):
        st = opt.state.get(p, {})
        for k in ("exp_avg", "exp_avg_sq"):
            if k in st:
                arrays[f"opt.{i}.{k}"] = st[k].detach().numpy().copy()
    return arrays


def _load_state(model: Any, opt: Any, arrays: dict[str, np.ndarray], step: int) -> None:
    import torch

    model.load_state_dict({k[6:]: torch.from_numpy(v) for k, v in arrays.items() if k.startswith("model.")})
    for i, p in enumerate(model.parameters()):
        if f"opt.{i}.exp_avg" in arrays:
            opt.state[p] = {"step": torch.tensor(float(step)),
                            "exp_avg": torch.from_numpy(arrays[f"opt.{i}.exp_avg"]).clone(),
                            "exp_avg_sq": torch.from_numpy(arrays[f"opt.{i}.exp_avg_sq"]).clone()}


def _save_state(state_dir: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    from safetensors.numpy import save_file

    from paramcad.io.atomic import atomic_path, write_text_atomic

    state_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(state_dir / "state.safetensors") as tmp:
        save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(tmp))
    write_text_atomic(state_dir / "state.json", json.dumps(meta, indent=1))


def _evaluate(model: Any, data: TrainData, points: int, seed: int) -> tuple[float, float]:
    """Validation BCE and per-label accuracy (threshold 0.5) on fixed subsets."""
    import torch

    from paramcad.semantics.pointnet2 import bce_loss

    rng = np.random.default_rng(seed)
    xs = _subsets(data.clouds, points, rng)
    model.eval()
    with torch.no_grad():
        logits = torch.cat([model(torch.from_numpy(xs[i:i + 32]), torch.from_numpy(data.features[i:i + 32]))
                            for i in range(0, len(xs), 32)])
    model.train()
    y = torch.from_numpy(data.labels)
    acc = float(((logits >= 0).float() == y).float().mean())
    return float(bce_loss(logits, y)), acc


def train_classifier(train: TrainData, val: TrainData, config: ClassifierTrainConfig = ClassifierTrainConfig(),
                     model_config: Any = None, state_dir: str | Path | None = None,
                     out_dir: str | Path | None = None, progress: bool = True,
                     log: Callable[[str], None] | None = None) -> tuple[Any, dict[str, list[float]]]:
    """Train (or resume) the classifier; returns the best model (by val loss) and the curves.

    ``out_dir``: the best model as shipped weights (safetensors + JSON).
    """
    import torch

    from paramcad.semantics.classifier import CLASSIFIER_KIND, model_arrays
    from paramcad.semantics.pointnet2 import LabelClassifier, PointNet2Config, bce_loss
    from paramcad.semantics.weights import save_weights

    mc = model_config or PointNet2Config()
    mc = replace(mc, n_features=train.features.shape[1],
                 feature_mean=tuple(float(x) for x in train.features.mean(axis=0)),
                 feature_std=tuple(float(x) for x in train.features.std(axis=0)))
    torch.manual_seed(config.seed)
    model = LabelClassifier(mc)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    lr_at = lambda s: config.lr * 0.5 * (1 + np.cos(np.pi * min(s, config.steps) / config.steps))  # noqa: E731
    curves: dict[str, list[float]] = {"step": [], "train_loss": [], "val_loss": [], "val_accuracy": [], "seconds": []}
    start, best, best_arrays, elapsed = 0, float("inf"), None, 0.0
    sdir = Path(state_dir) if state_dir is not None else None
    if sdir is not None and (sdir / "state.json").is_file():
        from safetensors.numpy import load_file

        meta = json.loads((sdir / "state.json").read_text())
        arrays = load_file(str(sdir / "state.safetensors"))
        start, best, curves, elapsed = meta["step"], meta["best"], meta["curves"], meta["seconds"]
        _load_state(model, opt, arrays, start)
        best_arrays = {k[5:]: v for k, v in arrays.items() if k.startswith("best.")} or None
    bar: Any = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=config.steps, initial=start, desc="classifier", unit="step")
    t0 = time.perf_counter() - elapsed
    running: list[float] = []
    step = start
    for step in range(start + 1, config.steps + 1):
        rng = np.random.default_rng((config.seed, step))
        torch.manual_seed(config.seed * 100003 + step)
        idx = rng.integers(0, len(train.clouds), size=config.batch)
        xs = _subsets(train.clouds[idx], config.points, rng)
        diag = np.linalg.norm(np.ptp(xs, axis=1), axis=1)[:, None, None]
        xs = xs + rng.normal(size=xs.shape).astype(np.float32) * (config.jitter * diag).astype(np.float32)
        for g in opt.param_groups:
            g["lr"] = lr_at(step - 1)
        loss = bce_loss(model(torch.from_numpy(xs), torch.from_numpy(train.features[idx])),
                        torch.from_numpy(train.labels[idx]))
        opt.zero_grad()
        loss.backward()
        opt.step()
        running.append(float(loss.detach()))
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{np.mean(running[-20:]):.4f}")
        out_of_time = (time.perf_counter() - t0) > 60.0 * config.max_minutes
        if step % config.eval_every == 0 or step == config.steps or out_of_time:
            vl, va = _evaluate(model, val, config.points, config.seed)
            for k, v in (("step", step), ("train_loss", float(np.mean(running))), ("val_loss", vl),
                         ("val_accuracy", va), ("seconds", time.perf_counter() - t0)):
                curves[k].append(float(v))
            running = []
            if log is not None:
                log(f"step {step}: train {curves['train_loss'][-1]:.4f} val {vl:.4f} acc {va:.4f}")
            if vl < best:
                best, best_arrays = vl, model_arrays(model)
        if sdir is not None and (step % config.save_every == 0 or out_of_time or step == config.steps):
            arrays = _state_arrays(model, opt)
            arrays.update({f"best.{k}": v for k, v in (best_arrays or {}).items()})
            _save_state(sdir, arrays, {"step": step, "best": best, "curves": curves,
                                       "seconds": time.perf_counter() - t0, "config": asdict(config)})
        if out_of_time:
            break
    if bar is not None:
        bar.close()
    if best_arrays is not None:
        model.load_state_dict({k: torch.from_numpy(v) for k, v in best_arrays.items()})
    model.eval()
    if out_dir is not None:
        save_weights(out_dir, model_arrays(model), {
            "kind": CLASSIFIER_KIND, "model": mc.as_dict(), "feature_names": list(FEATURE_NAMES),
            "feature_config": asdict(FeatureConfig()), "points": config.points,
            "train": asdict(config), "steps_done": step, "train_seconds": round(curves["seconds"][-1], 1)
            if curves["seconds"] else 0.0, "best_val_loss": best, "train_parts": len(train.clouds),
            "curves": curves})
    return model, curves


def main(argv: list[str] | None = None) -> int:
    """``python -m paramcad.semantics.train_classifier --data DIR``: train, save weights and curves."""
    import argparse

    import torch

    from paramcad.dataset import load
    from paramcad.semantics.classifier import DEFAULT_CLASSIFIER_DIR
    from paramcad.semantics.plots import plot_curves

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", default=str(DEFAULT_CLASSIFIER_DIR))
    ap.add_argument("--state", default="out/semantics/classifier_state", help="resumable training state")
    ap.add_argument("--features-cache", default="out/semantics/features.npz")
    ap.add_argument("--curves", default="out/semantics/classifier_curves.png")
    ap.add_argument("--steps", type=int, default=ClassifierTrainConfig.steps)
    ap.add_argument("--max-minutes", type=float, default=ClassifierTrainConfig.max_minutes)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    ds = load(args.data)
    table = feature_table(ds, args.features_cache, progress=True)
    train, val = train_data(ds, "train", table, "dense"), train_data(ds, "val", table, "points")
    cfg = ClassifierTrainConfig(steps=args.steps, max_minutes=args.max_minutes)
    _, curves = train_classifier(train, val, cfg, state_dir=args.state, out_dir=args.out, log=print)
    plot_curves(curves["step"], {"train BCE": curves["train_loss"], "val BCE": curves["val_loss"]}, args.curves,
                title="label classifier (Formula 4)", ylabel="binary cross-entropy", log=True)
    print(f"best val BCE {min(curves['val_loss']):.4f}, last val accuracy {curves['val_accuracy'][-1]:.4f}; "
          f"weights in {args.out}, curves in {args.curves}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
