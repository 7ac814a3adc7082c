"""``paramcad benchmark generate``: accuracy, distribution, controllability and speed of the shipped model.

On the dataset's test split (``--per-category`` parts of each category, the
first ones in id order), for each part's full condition (its six B-Rep
parameters, category and labels):

* accuracy: one sample per part (DDIM, ``--steps``, with the Formula 10
  correction), aligned to the part's true surface (rebuilt from its family
  parameters and tessellated) by ICP with PCA pre-alignment; one-sided
  point-to-surface distance (exact, to the mesh), mean-L2 Chamfer to the
  part's 2,048-point cloud and Hausdorff, each beside the sampling floor of
  two independent 2,048-point samples of that surface;
* distribution: MMD-CD, COV-CD, 1-NNA-CD of the generated set against the
  test parts of the category (same count), mean-L2 Chamfer after centring;
* controllability (the paper's Table 1): |g(x) - c| per parameter, mean, std
  and max, g = ``measure_cloud``, c = the B-Rep value, for the samplers:
  conditional with the correction (the paper's eta = 1e-3, ``eta_strong``, and
  ``generator.STRONG_CORRECTION``: eta_c 0.1 with weighted terms), conditional without it, and the
  unconditional branch of the same network (null condition: the
  classifier-free-guidance model trained with condition dropout), plus the
  floor: g on the part's own 2,048-point cloud against c (what the estimator
  itself misses);
* semantic consistency (the paper's Figure 7): cosine similarity between the
  shipped classifier's label probabilities on each sample and the requested
  label vector, per sampler, beside the same score on the test parts' own
  clouds (the classifier's ceiling);
* speed (``paramcad.benchmarks.generate_speed``, also a command of its own:
  ``paramcad benchmark generate-speed``): seconds per shape at 200 / 50 / 20 DDIM steps
  for 1,000 - 25,000 points (no correction, median of 3; and 2,048 points with the
  correction every step), at 1 and 2 torch threads; training seconds per epoch and the
  epoch where validation stopped improving, from the shipped checkpoint's run history if given.

``paramcad benchmark generate-compare`` (``compare_denoisers``) compares
checkpoints on the validation split instead: eps-MSE at fixed t and noise,
the share of sampled points outside the part's bounding box (+ a margin) and
|g(x) - c| per parameter, each also for the null condition (the v1 -> v2 table
of docs/generate.md).

Each section's result is written to ``OUT/sections/<name>.json`` as it
finishes, and skipped on a rerun (resumable). ``OUT/results.json``,
``OUT/tables.md`` and ``OUT/controllability.png`` are the outputs.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from paramcad.benchmarks.generate_speed import TRACKED_REFRESH, measure_speed, speed_markdown  # noqa: F401

__all__ = ["register", "run_generate_benchmark", "compare_denoisers", "compare_markdown"]


def _section(out: Path, name: str, fn: Callable[[], Any]) -> Any:
    from paramcad.io.atomic import write_json_atomic

    path = out / "sections" / f"{name}.json"
    if path.is_file():
        return json.loads(path.read_text())
    value = fn()
    write_json_atomic(path, value)
    return value


def _true_mesh(rec: Any) -> tuple[np.ndarray, np.ndarray]:
    """The part's exact solid rebuilt from its family and seed, tessellated (model frame: bbox-centred)."""
    from generators import get_family
    from paramcad.sampling import tessellate

    fam = get_family(rec.family)
    params = fam.sample(np.random.default_rng(list(rec.meta["seed_words"])))
    v, f = tessellate(fam.build(params), deflection=0.05)
    return v - (v.min(0) + v.max(0)) / 2, f


def _test_parts(data: str, per_category: int) -> list[Any]:
    from paramcad.dataset import load
    from paramcad.spec.params import CATEGORIES

    test = load(data).split("test")
    parts = []
    for cat in CATEGORIES:
        parts.extend(list(test.where(category=cat))[:per_category])
    return parts


def _condition(parts: list[Any]) -> Any:
    from paramcad.generate import Condition

    return Condition.from_raw(np.stack([p.params for p in parts]), [p.category for p in parts],
                              np.stack([p.labels for p in parts]).astype(np.float32))


MODES: tuple[str, ...] = ("corrected", "corrected_strong", "corrected_weighted", "uncorrected", "unconditional",
                          "estimator_floor")
"""The controllability columns, in table order."""


def _sample(ck: Any, cond: Any, steps: int, seed: int, correction: bool, batch: int = 6,
            n: int | None = None, eta_correction: float = 1e-3, ddim_eta: float = 0.0,
            condition_t_max: int | None | str = "default", guidance_scale: float = 1.0,
            length_box: float | None | str = "default",
            correction_weights: tuple[float, ...] | None = None,
            plane_refresh: int | None | str = "default") -> np.ndarray:
    """(B, 2048, 3) mm samples for ``cond`` (or ``n`` unconditional ones), in batches; x0_hat
    clamped, the condition interval, the length box and g's tracked mirror plane as in
    ``generate`` ("default": ``CONDITION_T_MAX``, ``LENGTH_BOX_MARGIN``, ``PLANE_REFRESH``);
    ``guidance_scale`` w of classifier-free guidance (1: plain conditional); ``correction_weights``
    those of Formula 10's terms (None: 1)."""
    import torch

    from paramcad.generate.generator import (CLIP_X0, CONDITION_T_MAX, LENGTH_BOX_MARGIN, PLANE_REFRESH,
                                             sampling_scheduler)
    from paramcad.generate.sampling import sample
    from paramcad.measure.cloud import measure_cloud

    total = cond.batch_size if cond is not None else int(n or 1)
    out = []
    for i in range(0, total, batch):
        sub = cond[slice(i, min(i + batch, total))] if cond is not None else None
        b = sub.batch_size if sub is not None else min(batch, total - i)
        s = sample(ck.model, sampling_scheduler(ck), sub, n_points=2048, steps=steps, correction=correction,
                   eta_correction=eta_correction,
                   batch_size=None if sub is not None else b, measure_fn=measure_cloud, eta=ddim_eta,
                   guidance_scale=guidance_scale,
                   generator=torch.Generator().manual_seed(seed + i), clip_x0=CLIP_X0,
                   condition_t_max=CONDITION_T_MAX if condition_t_max == "default" else condition_t_max,
                   length_box=LENGTH_BOX_MARGIN if length_box == "default" else length_box,
                   correction_weights=correction_weights,
                   plane_refresh=PLANE_REFRESH if plane_refresh == "default" else plane_refresh)
        out.append(s.points_mm.detach().numpy().astype(np.float64))
    return np.concatenate(out)


def _measure(clouds: np.ndarray) -> np.ndarray:
    import torch

    from paramcad.measure.cloud import measure_cloud

    with torch.no_grad():
        return np.concatenate([measure_cloud(torch.as_tensor(clouds[i:i + 8])).numpy()
                               for i in range(0, len(clouds), 8)])


def _dev_stats(dev: np.ndarray) -> dict[str, dict[str, float]]:
    from paramcad.spec.params import PARAMETER_NAMES

    out = {}
    for j, name in enumerate(PARAMETER_NAMES):
        col = dev[:, j][np.isfinite(dev[:, j])]
        out[name] = {"mean": float(col.mean()), "std": float(col.std()), "max": float(col.max()), "n": int(len(col))}
    return out


def _accuracy(parts: list[Any], clouds: np.ndarray) -> list[dict[str, Any]]:
    from tqdm import tqdm

    from paramcad import metrics

    rows = []
    for p, x in tqdm(list(zip(parts, clouds)), desc="accuracy", unit="part"):
        v, f = _true_mesh(p)
        ref = p.points - (p.points.min(0) + p.points.max(0)) / 2
        _, aligned, _ = metrics.icp(x - (x.min(0) + x.max(0)) / 2, ref, prealign=True)
        d = metrics.point_to_surface(aligned, v, f)
        floor, _ = metrics.sampling_floor_mesh(v, f, 2048, trials=3)
        rows.append({"id": p.id, "category": p.category, "family": p.family,
                     "p2s_mean_mm": float(d.mean()), "chamfer_mm": metrics.chamfer(aligned, ref),
                     "hausdorff_mm": metrics.hausdorff(aligned, ref), "floor_chamfer_mm": float(floor)})
    return rows


def _distribution(parts: list[Any], clouds: np.ndarray) -> dict[str, Any]:
    from paramcad import metrics
    from paramcad.spec.params import CATEGORIES

    def centred(x: np.ndarray) -> np.ndarray:
        return x - (x.min(0) + x.max(0)) / 2

    out = {}
    for cat in CATEGORIES:
        idx = [i for i, p in enumerate(parts) if p.category == cat]
        if len(idx) < 2:
            continue
        r = metrics.mmd_cov_1nna([centred(clouds[i]) for i in idx], [centred(parts[i].points) for i in idx])
        out[cat] = {k: float(v) for k, v in r.items() if np.isscalar(v)}
    return out


def _semantic_consistency(parts: list[Any], clouds: dict[str, np.ndarray]) -> dict[str, Any]:
    """Paper Figure 7: cosine(classify(x), requested label vector), per sampler (shipped classifier)."""
    from paramcad.errors import ParamCadError

    try:
        from paramcad.semantics.classifier import classify, load_classifier

        load_classifier()
    except (ImportError, ParamCadError) as e:  # the semantics stage is optional for this benchmark
        return {"skipped": f"no classifier: {e}"}
    target = np.stack([p.labels for p in parts]).astype(np.float64)
    out: dict[str, Any] = {}
    sets = {**clouds, "test_parts": np.stack([p.points for p in parts]).astype(np.float64)}
    for mode, xs in sets.items():
        prob = np.stack([classify(x) for x in xs])
        cos = (prob * target).sum(1) / np.maximum(np.linalg.norm(prob, axis=1) * np.linalg.norm(target, axis=1),
                                                    1e-12)
        out[mode] = {"mean": float(cos.mean()), "std": float(cos.std()), "n": int(len(cos))}
    return out


def _training(run: Path | None, ck: Any) -> dict[str, Any]:
    meta = ck.metadata
    out: dict[str, Any] = {"steps": meta.get("steps"), "train_parts": meta.get("train_parts"),
                           "batch_size": meta.get("train_config", {}).get("batch_size")}
    hist_path = None if run is None else run / "history.json"
    if hist_path is None or not hist_path.is_file():
        return out
    hist = json.loads(hist_path.read_text())
    tr = [h for h in hist if "loss" in h]
    val = [h for h in hist if "val_mse" in h]
    steps_per_epoch = meta["train_parts"] / out["batch_size"]
    # median over consecutive history rows: robust to the clock restarting at a resume
    rates = [(b["time_s"] - a["time_s"]) / (b["step"] - a["step"]) for a, b in zip(tr, tr[1:])
             if b["step"] > a["step"] and b["time_s"] > a["time_s"]]
    if rates:
        out["seconds_per_step"] = float(np.median(rates))
        out["seconds_per_epoch"] = out["seconds_per_step"] * steps_per_epoch
        out["epochs"] = tr[-1]["step"] / steps_per_epoch
    if val:
        best = min(h["val_mse"] for h in val)
        first = next(h for h in val if h["val_mse"] <= 1.05 * best)
        out["val_mse_best"] = best
        out["epochs_to_convergence"] = first["step"] / steps_per_epoch
        out["convergence_rule"] = "first validation within 5 % of the best val eps-MSE"
        out["val_last"] = val[-1]
    return out


def run_generate_benchmark(data: str, out: str | Path, per_category: int = 10, steps: int = 200,
                           checkpoint: str | None = None, run: str | None = None, seed: int = 0,
                           eta_strong: float | None = 0.1, weighted: bool = True) -> dict[str, Any]:
    """Run every section (resumable); returns and writes the results.

    ``weighted``: also the sampler ``corrected_weighted``, Formula 10 with
    ``generator.STRONG_CORRECTION`` (its eta_c and term weights).
    """
    import torch

    from paramcad.generate.generator import STRONG_CORRECTION, load_default_model
    from paramcad.io.atomic import write_json_atomic, write_text_atomic

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ck = load_default_model(checkpoint)
    parts = _test_parts(data, per_category)
    cond = _condition(parts)
    truth = np.stack([p.params for p in parts])
    res: dict[str, Any] = {"checkpoint": str(ck.path), "steps": steps, "per_category": per_category,
                           "parts": [p.id for p in parts]}
    clouds: dict[str, np.ndarray] = {}
    modes: list[tuple[str, dict[str, Any]]] = [("corrected", dict(correction=True))]
    if eta_strong:
        modes.append(("corrected_strong", dict(correction=True, eta_correction=eta_strong)))
    if weighted:
        modes.append(("corrected_weighted", dict(correction=True, **STRONG_CORRECTION)))
    modes += [("uncorrected", dict(correction=False)), ("unconditional", dict(correction=False))]
    for mode, kw in modes:
        npy = out / "sections" / f"clouds_{mode}.npy"
        if not npy.is_file():
            c = None if mode == "unconditional" else cond
            x = _sample(ck, c, steps, seed, n=len(parts), **kw)
            npy.parent.mkdir(parents=True, exist_ok=True)
            np.save(npy.with_suffix(".tmp.npy"), x)
            npy.with_suffix(".tmp.npy").rename(npy)
        clouds[mode] = np.load(npy)
    res["controllability"] = _section(out, "controllability", lambda: {
        **{mode: _dev_stats(np.abs(_measure(clouds[mode]) - truth)) for mode in clouds},
        "estimator_floor": _dev_stats(np.abs(_measure(np.stack([p.points for p in parts]).astype(np.float64))
                                             - truth)),
    })
    res["accuracy"] = _section(out, "accuracy", lambda: _accuracy(parts, clouds["corrected"]))
    res["distribution"] = _section(out, "distribution", lambda: _distribution(parts, clouds["corrected"]))
    res["semantic_consistency"] = _section(out, "semantic_consistency",
                                           lambda: _semantic_consistency(parts, clouds))
    res["speed"] = _section(out, "speed", lambda: measure_speed(ck))
    res["training"] = _section(out, "training", lambda: _training(None if run is None else Path(run), ck))
    write_json_atomic(out / "results.json", res)
    write_text_atomic(out / "tables.md", tables_markdown(res))
    _plot(res, out / "controllability.png")
    return res


def tables_markdown(res: dict[str, Any]) -> str:
    from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES

    units = {"length": "mm", "curvature": "mm⁻¹", "thickness": "mm", "symmetry": "", "volume": "cm³",
             "local_thickness": "mm"}
    paper = {"length": 2.3, "curvature": 0.015, "thickness": 0.8, "symmetry": 0.02, "volume": 1.5,
             "local_thickness": 0.6}
    cols = [m for m in MODES if m in res["controllability"]]
    lines = [f"Controllability |g(x) − c| (mean ± std / max), {len(res['parts'])} test conditions, "
             f"{res['steps']} DDIM steps", "",
             "| parameter | paper Table 1 | " + " | ".join(m.replace("_", " ") for m in cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    c = res["controllability"]
    for name in PARAMETER_NAMES:
        cells = [f"{c[m][name]['mean']:.3g} ± {c[m][name]['std']:.2g} / {c[m][name]['max']:.3g}" for m in cols]
        lines.append(f"| {name} ({units[name]}) | {paper[name]} | " + " | ".join(cells) + " |")
    lines += ["", "Accuracy after ICP (mm, mean over parts), beside the 2,048-point sampling floor", "",
              "| category | parts | point→surface | Chamfer | floor (Chamfer) | Hausdorff |", "|---|---|---|---|---|---|"]
    acc = res["accuracy"]
    for cat in CATEGORIES:
        rows = [r for r in acc if r["category"] == cat]
        if rows:
            m = {k: np.mean([r[k] for r in rows]) for k in ("p2s_mean_mm", "chamfer_mm", "floor_chamfer_mm",
                                                            "hausdorff_mm")}
            lines.append(f"| {cat} | {len(rows)} | {m['p2s_mean_mm']:.2f} | {m['chamfer_mm']:.2f} | "
                         f"{m['floor_chamfer_mm']:.2f} | {m['hausdorff_mm']:.1f} |")
    lines += ["", "Distribution against the test parts of the category (mean-L2 Chamfer, mm)", "",
              "| category | MMD-CD | COV-CD | 1-NNA-CD |", "|---|---|---|---|"]
    for cat, d in res["distribution"].items():
        lines.append(f"| {cat} | {d.get('mmd_cd', float('nan')):.2f} | {d.get('cov_cd', float('nan')):.2f} | "
                     f"{d.get('nna_cd', d.get('1nna_cd', float('nan'))):.2f} |")
    sc = res.get("semantic_consistency", {})
    if sc and "skipped" not in sc:
        lines += ["", "Semantic consistency: cosine(classifier probabilities, requested labels), mean ± std", "",
                  "| samples | consistency |", "|---|---|"]
        lines += [f"| {m} | {v['mean']:.3f} ± {v['std']:.3f} |" for m, v in sc.items()]
    lines += [""] + speed_markdown(res["speed"])
    tr = res["training"]
    lines += ["", "Training: " + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                                           for k, v in tr.items() if not isinstance(v, dict))]
    return "\n".join(lines) + "\n"


def _plot(res: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from paramcad.io.atomic import atomic_path
    from paramcad.spec.params import PARAMETER_NAMES, normalisation_vector

    s = normalisation_vector()
    modes = [m for m in MODES if m in res["controllability"]]
    fig, ax = plt.subplots(figsize=(9, 4))
    w = 0.8 / len(modes)
    for k, m in enumerate(modes):
        vals = [res["controllability"][m][n]["mean"] * s[j] for j, n in enumerate(PARAMETER_NAMES)]
        ax.bar(np.arange(6) + (k - (len(modes) - 1) / 2) * w, vals, w, label=m)
    ax.set_xticks(np.arange(6), PARAMETER_NAMES, rotation=15)
    ax.set_ylabel("mean |g(x) - c| x normalisation")
    ax.set_yscale("log")
    ax.legend()
    ax.set_title("Controllability on the test conditions")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def compare_denoisers(checkpoints: dict[str, str], data: str, split: str = "val", n_parts: int = 12,
                      steps: int = 200, timesteps: tuple[int, ...] = (20, 100, 300), seed: int = 0,
                      margin_mm: float = 20.0, ddim_etas: tuple[float, ...] = (0.0,),
                      condition_t_max: tuple[int | None | str, ...] = ("default",),
                      guidance_scales: tuple[float, ...] = (1.0,),
                      length_boxes: tuple[float | None | str, ...] = ("default",)) -> dict[str, Any]:
    """Checkpoints side by side on ``n_parts`` parts of ``split`` (evenly spaced in id order, so every
    category appears); one torch thread. Per checkpoint, full condition and null condition:

    * ``mse_t<t>``: eps-MSE at timestep t, the same noise (seed) for every checkpoint;
      ``x0_rms_mm_t<t>``: the same error as the RMS of x0_hat - x0 per coordinate, mm
      (what the condition can improve at high t, where the eps-MSE is ~1e-4);
    * ``outside``: share of the points of a ``steps``-step DDIM sample (no correction, x0_hat
      clamped as in ``generate``) outside the part's bounding box grown by ``margin_mm`` (model
      frame, no re-centring), mean over parts;
    * ``cd_mm``: mean-L2 Chamfer of the sample (re-centred) to the part's 2,048-point cloud;
    * ``dev``: mean |g(x) - c| per parameter (g = ``measure_cloud``, c = the B-Rep value);
    * ``seconds``: wall time of the sampling (n_parts shapes);
    * the sample figures again with suffix ``_eta<e>`` for each DDIM eta in ``ddim_etas`` other than 0,
      with suffix ``_tmax<T>`` (``_tmaxall``: every step) for each ``condition_t_max`` other
      than "default" (``generate``'s ``CONDITION_T_MAX``), with suffix ``_w<w>`` for each
      classifier-free guidance scale in ``guidance_scales`` other than 1 (the null condition's
      figures are its w = 1 ones: guidance changes nothing there), and with suffix
      ``_box<m>`` (``_nobox``: None) for each length-box margin in ``length_boxes`` other
      than "default" (``generate``'s ``LENGTH_BOX_MARGIN``; no effect on the null condition).

    ``res["oracle"]["mse_t<t>"]`` is the eps-MSE of the Bayes-optimal denoiser that knows each part
    (``_oracle_eps``), with the same noise: the floor no network can beat. At small t it is
    ~2/3, not 0: the noise along the surface cannot be told from the surface itself.
    """
    import torch

    from paramcad.generate import Condition
    from paramcad.generate.generator import load_default_model
    from paramcad.generate.train import load_train_data
    from paramcad.metrics_torch import chamfer_torch
    from paramcad.spec.params import PARAMETER_NAMES

    torch.set_num_threads(1)
    val = load_train_data(data, split)
    idx = torch.as_tensor(np.unique(np.linspace(0, len(val) - 1, min(n_parts, len(val))).round().astype(int)))
    cond = val.condition(idx)
    pts = val.points[idx]  # (P, 2048, 3) mm, bbox-centred
    truth = val.params[idx].numpy()
    lo, hi = pts.amin(1, keepdim=True) - margin_mm, pts.amax(1, keepdim=True) + margin_mm
    res: dict[str, Any] = {"split": split, "parts": [val.ids[i] for i in idx.tolist()], "steps": steps,
                           "margin_mm": margin_mm, "timesteps": list(timesteps), "models": {}, "oracle": {},
                           "ddim_etas": list(ddim_etas), "condition_t_max": list(condition_t_max),
                           "guidance_scales": list(guidance_scales), "length_boxes": list(length_boxes)}
    for name, path in checkpoints.items():
        ck = load_default_model(path)
        scale = ck.coord_scale_mm
        if not res["oracle"]:
            g = torch.Generator().manual_seed(seed + 12345)
            for t in timesteps:  # the same noise draws as the models' conditioned eps-MSE below
                noise = torch.randn(pts.shape, generator=g)
                eps = _oracle_eps(val.dense[idx] / scale, pts / scale, noise, float(ck.scheduler.alphas_cumprod[t]))
                res["oracle"][f"mse_t{t}"] = float(torch.mean((eps - noise) ** 2))
        x0 = pts / scale
        row: dict[str, Any] = {"checkpoint": str(path), "local_blocks": ck.config.local_blocks}
        for label, c in (("cond", cond), ("null", Condition.null(len(idx)))):
            r: dict[str, Any] = {}
            g = torch.Generator().manual_seed(seed + 12345)
            with torch.no_grad():
                for t in timesteps:
                    noise = torch.randn(x0.shape, generator=g)
                    tt = torch.full((len(idx),), t, dtype=torch.long)
                    eps = ck.model(ck.scheduler.add_noise(x0, noise, tt), tt, c)
                    r[f"mse_t{t}"] = float(torch.mean((eps - noise) ** 2))
                    ab = float(ck.scheduler.alphas_cumprod[t])  # x0_hat - x0 = -sqrt((1 - ab) / ab) (eps_hat - eps)
                    r[f"x0_rms_mm_t{t}"] = scale * (r[f"mse_t{t}"] * (1.0 - ab) / ab) ** 0.5
            _sample(ck, c[slice(0, 1)], 1, seed, correction=False)  # warm-up (lazy imports, thread pool)
            for eta, tmax, w, box in _variants(ddim_etas, condition_t_max, guidance_scales, length_boxes):
                sfx = _variant_suffix(eta, tmax, w, box)
                base = _variant_suffix(eta, tmax, 1.0, length_boxes[0])
                if label == "null" and "seconds" + base in r:  # no length, and eps_u + w (eps_u - eps_u)
                    r.update({key + sfx: r[key + base] for key in _SAMPLE_KEYS})
                    continue
                t0 = time.perf_counter()
                x = torch.as_tensor(_sample(ck, c, steps, seed, correction=False, ddim_eta=eta, condition_t_max=tmax,
                                            guidance_scale=w, length_box=box))
                r["seconds" + sfx] = time.perf_counter() - t0
                out = ((x < lo) | (x > hi)).any(-1).double().mean(1)
                r["outside" + sfx] = float(out.mean())
                r["outside_per_part" + sfx] = [float(v) for v in out]
                xc = x - (x.amin(1, keepdim=True) + x.amax(1, keepdim=True)) / 2
                r["cd_mm" + sfx] = float(chamfer_torch(xc.float(), pts).mean())
                dev = np.abs(_measure(x.numpy()) - truth)
                r["dev" + sfx] = {n: float(np.nanmean(dev[:, j])) for j, n in enumerate(PARAMETER_NAMES)}
            row[label] = r
        res["models"][name] = row
    return res


_SAMPLE_KEYS = ("seconds", "outside", "outside_per_part", "cd_mm", "dev")


def _variants(etas: Any, tmaxes: Any, scales: Any, boxes: Any = ("default",)
              ) -> list[tuple[float, int | None | str, float, float | None | str]]:
    """Sampler variants of ``compare_denoisers``: every (DDIM eta, condition interval, guidance,
    length box), with w = 1 and the first box first (the null condition's other rows copy it)."""
    ws = sorted(set(scales), key=lambda w: (w != 1.0, list(scales).index(w)))
    return [(e, m, w, b) for m in tmaxes for e in etas for w in ws for b in dict.fromkeys(boxes)]


def _variant_suffix(eta: float, tmax: int | None | str, w: float = 1.0, box: float | None | str = "default") -> str:
    """Result-key suffix of a sampler variant of ``compare_denoisers``."""
    sfx = "" if eta == 0 else f"_eta{eta:g}"
    sfx = sfx if tmax == "default" else sfx + ("_tmaxall" if tmax is None else f"_tmax{tmax}")
    sfx = sfx if w == 1.0 else sfx + f"_w{w:g}"
    return sfx if box == "default" else sfx + ("_nobox" if box is None else f"_box{box:g}")


def _oracle_eps(dense: Any, x0: Any, noise: Any, abar: float, chunk: int = 256) -> Any:
    """E[eps | x_t] when x_0 is a uniform point of the part's dense cloud: (P, N, 3).

    dense : (P, M, 3) the part's dense cloud; x0, noise : (P, N, 3); x_t = sqrt(abar) x0 + sqrt(1 - abar) noise.
    Posterior weights over the M dense points, softmax(-|x_t - sqrt(abar) y_j|^2 / (2 (1 - abar))).
    """
    import torch

    a, s = abar ** 0.5, (1.0 - abar) ** 0.5
    xt = a * x0 + s * noise
    y = a * dense.double()
    out = torch.empty_like(xt)
    for i in range(0, xt.shape[1], chunk):
        q = xt[:, i:i + chunk].double()
        w = torch.softmax(-torch.cdist(q, y).square() / (2 * s * s), dim=-1)  # (P, n, M)
        out[:, i:i + chunk] = ((q - w @ y) / s).to(out.dtype)
    return out


def compare_markdown(res: dict[str, Any]) -> str:
    """The ``compare_denoisers`` result as one Markdown table (a column per checkpoint x condition)."""
    from paramcad.spec.params import PARAMETER_NAMES

    cols = [(m, c) for m in res["models"] for c in ("cond", "null")]
    head = "| | " + " | ".join(f"{m} ({'condition' if c == 'cond' else 'null condition'})" for m, c in cols) + " |"
    lines = [head, "|---" * (len(cols) + 1) + "|"]

    def add(label: str, get: Callable[[dict[str, Any]], float], fmt: str) -> None:
        lines.append(f"| {label} | " + " | ".join(format(get(res["models"][m][c]), fmt) for m, c in cols) + " |")

    for t in res["timesteps"]:
        add(f"eps-MSE t = {t}", lambda r, t=t: r[f"mse_t{t}"], ".3g")
    for t in res["timesteps"]:
        if all(f"x0_rms_mm_t{t}" in res["models"][m][c] for m, c in cols):
            add(f"x0_hat RMS error (mm) t = {t}", lambda r, t=t: r[f"x0_rms_mm_t{t}"], ".3g")
    if res.get("oracle"):
        lines.append("| eps-MSE floor (oracle that knows the part) t = " + ", ".join(str(t) for t in res["timesteps"])
                     + " | " + ", ".join(f"{res['oracle'][f'mse_t{t}']:.3f}" for t in res["timesteps"])
                     + " |" + " |" * (len(cols) - 1))
    for eta, tmax, w, box in _variants(res.get("ddim_etas", [0.0]), res.get("condition_t_max", ["default"]),
                                       res.get("guidance_scales", [1.0]), res.get("length_boxes", ["default"])):
        sfx = _variant_suffix(eta, tmax, w, box)
        tag = ("" if eta == 0 else f", DDIM eta {eta:g}") + (
            "" if tmax == "default" else ", condition at every t" if tmax is None else f", condition at t <= {tmax}") + (
            "" if w == 1.0 else f", guidance w {w:g}") + (
            "" if box == "default" else ", no length box" if box is None else f", length box {box:g}")
        add(f"% points > {res['margin_mm']:g} mm outside the bbox{tag}", lambda r, s=sfx: 100 * r["outside" + s], ".1f")
        add(f"CD to the part (mm, centred){tag}", lambda r, s=sfx: r["cd_mm" + s], ".1f")
        for n in PARAMETER_NAMES:
            add(f"abs(g - c) {n}{tag}", lambda r, n=n, s=sfx: r["dev" + s][n], ".4g")
        add(f"sampling s ({len(res['parts'])} shapes){tag}", lambda r, s=sfx: r["seconds" + s], ".1f")
    return "\n".join(lines) + "\n"


def _tmax_arg(v: str) -> int | None | str:
    """``--condition-t-max`` value: "default", "all" (None: every step) or an int."""
    return v if v == "default" else None if v == "all" else int(v)


def _box_arg(v: str) -> float | None | str:
    """``--length-box`` value: "default", "off" (None: no box) or a positive margin."""
    if v in ("default", "off"):
        return v if v == "default" else None
    try:
        m = float(v)
    except ValueError:
        m = float("nan")
    if not m > 0:
        raise argparse.ArgumentTypeError(f"expected 'default', 'off' or a positive margin, got {v!r}")
    return m


def _cmd_compare(args: argparse.Namespace) -> int:
    from paramcad.io.atomic import write_json_atomic, write_text_atomic

    cks = dict(item.split("=", 1) for item in args.checkpoint)
    res = compare_denoisers(cks, args.data, args.split, args.parts, args.steps, timesteps=tuple(args.timesteps),
                            seed=args.seed, ddim_etas=tuple(args.ddim_eta),
                            condition_t_max=tuple(_tmax_arg(v) for v in args.condition_t_max),
                            guidance_scales=tuple(args.guidance),
                            length_boxes=tuple(args.length_box))
    md = compare_markdown(res)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out / "compare.json", res)
        write_text_atomic(out / "compare.md", md)
    print(md)
    return 0


def step_timing(points: int = 2048, threads: tuple[int, ...] = (1, 2), repeats: int = 30,
                local: tuple[tuple[int, int, int], ...] = ((0, 16, 64), (1, 16, 64), (2, 16, 64), (2, 8, 64),
                                                           (2, 16, 32))) -> list[dict[str, Any]]:
    """Milliseconds of one denoiser call (batch 1, ``points`` points, no grad; median and first quartile of
    ``repeats``) for each (local_blocks, local_k, local_width), and of ``knn_indices`` alone, per thread count.
    Random weights (the cost does not depend on them); a timing, not a test."""
    import torch

    from paramcad.generate.model import Denoiser, DenoiserConfig, knn_indices

    def ms(fn: Callable[[], Any]) -> tuple[float, float]:
        for _ in range(3):
            fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts) * 1e3), float(np.quantile(ts, 0.25) * 1e3)

    x = torch.randn(1, points, 3, generator=torch.Generator().manual_seed(0)) * 0.5
    rows = []
    before = torch.get_num_threads()
    try:
        for th in threads:
            torch.set_num_threads(th)
            with torch.no_grad():
                for k in sorted({k for _, k, _ in local}):
                    med, q1 = ms(lambda k=k: knn_indices(x, k))
                    rows.append({"what": f"knn_indices k={k}", "threads": th, "ms": med, "ms_q25": q1})
                for nb, k, w in local:
                    m = Denoiser(DenoiserConfig(local_blocks=nb, local_k=k, local_width=w)).eval()
                    med, q1 = ms(lambda m=m: m(x, 20))
                    rows.append({"what": f"denoiser local_blocks={nb} k={k} width={w}", "threads": th,
                                 "ms": med, "ms_q25": q1})
    finally:
        torch.set_num_threads(before)
    return rows


def _cmd_step(args: argparse.Namespace) -> int:
    rows = step_timing(args.points, tuple(args.threads), args.repeats)
    print(f"| what ({args.points} points, batch 1) | threads | median ms | first quartile ms |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['what']} | {r['threads']} | {r['ms']:.1f} | {r['ms_q25']:.1f} |")
    return 0


def _cmd(args: argparse.Namespace) -> int:
    res = run_generate_benchmark(args.data, args.out, args.per_category, args.steps, args.checkpoint, args.run,
                                 args.seed, args.eta_strong or None, not args.no_weighted)
    print(tables_markdown(res))
    return 0


def register(bsub: argparse._SubParsersAction) -> None:
    s = bsub.add_parser("generate", help="accuracy, distribution, controllability and speed of the generator")
    s.add_argument("--data", required=True, help="dataset directory (its test split is used)")
    s.add_argument("--out", default="out/benchmark/generate")
    s.add_argument("--per-category", type=int, default=10)
    s.add_argument("--steps", type=int, default=200)
    s.add_argument("--checkpoint", help="checkpoint folder (default: the shipped model)")
    s.add_argument("--run", help="training run directory (for the training-time figures)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--eta-strong", type=float, default=0.1,
                   help="also sample with this Formula 10 step size (0: skip); the paper's 1e-3 is always run")
    s.add_argument("--no-weighted", action="store_true",
                   help="skip the sampler with paramcad.generate.generator.STRONG_CORRECTION (eta and weights)")
    s.set_defaults(func=_cmd)
    c = bsub.add_parser("generate-compare", help="denoiser checkpoints side by side on the validation split")
    c.add_argument("--data", required=True, help="dataset directory")
    c.add_argument("--checkpoint", action="append", required=True, metavar="NAME=DIR",
                   help="a checkpoint folder and its column name (repeatable)")
    c.add_argument("--split", default="val")
    c.add_argument("--parts", type=int, default=12)
    c.add_argument("--steps", type=int, default=200)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--ddim-eta", type=float, nargs="+", default=[0.0],
                   help="DDIM eta values to sample with (0: deterministic, the default of generate)")
    c.add_argument("--timesteps", type=int, nargs="+", default=[20, 100, 300],
                   help="timesteps of the eps-MSE rows (add 600 850 950 to see what the condition does)")
    c.add_argument("--condition-t-max", nargs="+", default=["default"], metavar="T",
                   help="condition intervals to sample with: 'default' (generate's CONDITION_T_MAX), "
                        "'all' (every step, the paper) or a timestep")
    c.add_argument("--guidance", type=float, nargs="+", default=[1.0], metavar="W",
                   help="classifier-free guidance scales to sample with (1: plain conditional, generate's default)")
    c.add_argument("--length-box", nargs="+", type=_box_arg, default=["default"], metavar="M",
                   help="length-box margins to sample with: 'default' (generate's LENGTH_BOX_MARGIN), "
                        "'off' (no box, the paper) or a margin")
    c.add_argument("--out", help="folder for compare.json and compare.md")
    c.set_defaults(func=_cmd_compare)
    t = bsub.add_parser("generate-step", help="milliseconds of one denoiser call, with and without local blocks")
    t.add_argument("--points", type=int, default=2048)
    t.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    t.add_argument("--repeats", type=int, default=30)
    t.set_defaults(func=_cmd_step)
