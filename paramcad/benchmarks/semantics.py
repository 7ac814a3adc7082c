"""``paramcad benchmark semantics`` (= ``paramcad eval semantics``): the issue-5 figures and tables.

On the test split (clouds the classifier never saw in training):
- per-label accuracy, precision, recall, F1 and support; overall (per-label
  mean) accuracy, exact-match ratio, micro and macro F1; the paper's Figure 7a
  labels; the label confusion matrix PNG (Figure 2a);
- the semantic consistency score (cosine similarity of predicted
  probabilities and target label vectors) and its histogram (Figure 7b);
- the mapping: parameters mapped from the predicted probabilities against the
  measured ones (MAE), share inside the design bounds, the paper's worked
  examples, and the Figure 2b plot (semantic score vs mapped parameter);
- primitive detection against the exact B-Rep of family parts at 2,048 and
  16,384 points (``paramcad.semantics.primitive_eval``), and blend radii fitted
  from those points (``paramcad.semantics.blends``) against the faces whose
  radius is a family blend parameter.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from paramcad.spec.labels import LABEL_NAMES
from paramcad.spec.params import PARAMETER_NAMES, PARAMETER_UNITS, bounds_for

__all__ = ["register", "label_metrics", "consistency", "run_semantics_benchmark", "primitive_table",
           "FIGURE7_LABELS"]

# The paper's Figure 7a shows eight frequent labels; ours (the ones it names plus frequent ones).
BLEND_MIN_POINTS = 8  # a true blend face counts when at least this many of the cloud's points lie on it

FIGURE7_LABELS: tuple[str, ...] = ("symmetrical structure", "streamlined", "modular interface", "surface continuity",
                                   "hollow shell", "rounded corners", "mounting holes", "revolved form")


def label_metrics(probs: np.ndarray, truth: np.ndarray, threshold: float = 0.5) -> dict[str, Any]:
    """Per-label and overall multi-label metrics. probs, truth : (n, 50)."""
    pred = probs >= threshold
    y = truth > 0.5
    tp = (pred & y).sum(0).astype(float)
    fp = (pred & ~y).sum(0).astype(float)
    fn = (~pred & y).sum(0).astype(float)
    acc = (pred == y).mean(0)
    prec = np.divide(tp, tp + fp, out=np.full_like(tp, np.nan), where=(tp + fp) > 0)
    rec = np.divide(tp, tp + fn, out=np.full_like(tp, np.nan), where=(tp + fn) > 0)
    f1 = np.divide(2 * tp, 2 * tp + fp + fn, out=np.full_like(tp, np.nan), where=(2 * tp + fp + fn) > 0)
    conf = y.astype(float).T @ pred.astype(float)  # [true i, predicted j] co-occurrence
    return {
        "per_label": {n: {"accuracy": float(acc[i]), "precision": float(prec[i]), "recall": float(rec[i]),
                          "f1": float(f1[i]), "support": int(y[:, i].sum())} for i, n in enumerate(LABEL_NAMES)},
        "overall_accuracy": float(acc.mean()),
        "exact_match": float((pred == y).all(1).mean()),
        "micro_f1": float(2 * tp.sum() / max(2 * tp.sum() + fp.sum() + fn.sum(), 1)),
        "macro_f1": float(np.nanmean(f1[y.sum(0) > 0])),
        "confusion": conf,
    }


def consistency(probs: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(n,) cosine similarity of predicted probabilities and target label vectors (paper section IV.C)."""
    num = (probs * truth).sum(1)
    den = np.linalg.norm(probs, axis=1) * np.linalg.norm(truth, axis=1)
    return num / np.maximum(den, 1e-12)


def _md(headers: list[str], rows: list[list[Any]]) -> str:
    def f(x: Any) -> str:
        if isinstance(x, float):
            return "–" if not np.isfinite(x) else f"{x:.3f}"
        return str(x)

    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(f(x) for x in r) + " |" for r in rows]
    return "\n".join(lines)


def primitive_table(parts_per_family: int = 3, counts: tuple[int, ...] = (2048, 16384), seed: int = 7000) -> dict[str, Any]:
    """Detection and blend-radius scores summed over family parts built from seeds outside the dataset."""
    from generators import FAMILIES
    from paramcad.parts import make_part
    from paramcad.primitives import detect_primitives
    from paramcad.semantics.blends import BlendConfig, detected_blends, fit_blends
    from paramcad.semantics.features import FeatureConfig
    from paramcad.semantics.primitive_eval import (blend_values, face_radii, sample_faces, score_blends,
                                                   score_detections, truth_surfaces)

    fc = FeatureConfig()
    acc: dict[int, dict[str, list[float]]] = {n: {} for n in counts}
    for fam in FAMILIES:
        for k in range(parts_per_family):
            part = make_part(fam, seed + k)
            surfaces, faces, owner = truth_surfaces(part.solid)
            fkind, frad = face_radii(faces)
            values = blend_values(part.params)
            length = float(part.measurement.length)
            for n in counts:
                pts, nrm, sid = sample_faces(faces, owner, n, seed=k)
                fid = sample_faces(faces, np.arange(len(faces)), n, seed=k)[2]  # same points, face ids
                diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
                thr = fc.distance * diag
                t0 = time.perf_counter()
                dets = detect_primitives(pts, nrm, distance_threshold=thr,
                                         min_support=fc.min_support * n, max_models=fc.max_models, seed=0)
                t1 = time.perf_counter()
                blends = (fit_blends(pts, nrm, dets, thr, BlendConfig(max_radius=fc.small_cylinder * length))
                          + detected_blends(dets, fc.small_cylinder * length, thr))
                t2 = time.perf_counter()
                sc = score_detections(dets, surfaces, sid, pts, fc.min_support * n, length)
                bs = score_blends(blends, fid, fkind, frad, values, BLEND_MIN_POINTS)
                a = acc[n]
                for key in ("n_truth", "n_found", "n_detected", "n_false"):
                    a.setdefault(key, []).append(getattr(sc, key))
                for key in ("plane_normal_deg", "cylinder_axis_deg", "cylinder_radius_mm", "hole_centre_mm",
                            "hole_radius_mm"):
                    a.setdefault(key, []).extend(getattr(sc, key))
                for key in ("n_truth", "n_found", "n_fitted", "n_false", "n_g2"):
                    a.setdefault("blend_" + key, []).append(getattr(bs, key))
                a.setdefault("blend_error_mm", []).extend(bs.radius_error_mm)
                a.setdefault("blend_relative", []).extend(
                    float(e / r) for e, r in zip(bs.radius_error_mm, bs.true_radius_mm))
                a.setdefault("blend_g2_relative", []).extend(bs.g2_relative)
                a.setdefault("seconds", []).append(t1 - t0)
                a.setdefault("blend_seconds", []).append(t2 - t1)

    def stat(a: dict[str, list[float]], key: str) -> str:
        v = np.asarray(a.get(key, []))
        return "–" if len(v) == 0 else f"{np.median(v):.3f} / {np.percentile(v, 90):.3f} ({len(v)})"

    def share(a: dict[str, list[float]], num: str, den: str) -> str:
        return f"{sum(a[num]) / max(sum(a[den]), 1):.3f}"

    rows, brows = [], []
    for n, a in acc.items():
        rows.append([n, sum(a["n_truth"]), share(a, "n_found", "n_truth"), share(a, "n_false", "n_detected"),
                     stat(a, "plane_normal_deg"), stat(a, "cylinder_axis_deg"), stat(a, "cylinder_radius_mm"),
                     stat(a, "hole_centre_mm"), stat(a, "hole_radius_mm"), f"{np.mean(a['seconds']):.2f}"])
        brows.append([n, int(sum(a["blend_n_truth"])), share(a, "blend_n_found", "blend_n_truth"),
                      int(sum(a["blend_n_fitted"])), share(a, "blend_n_false", "blend_n_fitted"),
                      stat(a, "blend_error_mm"), stat(a, "blend_relative"),
                      f"{int(sum(a['blend_n_g2']))}: {stat(a, 'blend_g2_relative')}", f"{np.mean(a['blend_seconds']):.2f}"])
    md = _md(["points", "true primitives", "found", "false share of detections", "plane normal ° (median / P90 (n))",
              "cylinder axis °", "cylinder radius mm", "hole/boss centre mm", "hole/boss radius mm", "s / cloud"], rows)
    bmd = _md(["points", "true blend faces", "found", "fits", "false share of fits", "radius error mm (median / P90 (n))",
               "relative radius error", "fits on G2 blends: relative to nominal", "s / cloud"], brows)
    return {"raw": {n: {k: list(map(float, v)) for k, v in a.items()} for n, a in acc.items()}, "markdown": md,
            "blend_markdown": bmd, "parts": parts_per_family * len(FAMILIES)}


def _figure2b(probs: np.ndarray, params: np.ndarray, out: Path) -> Path:
    from paramcad.semantics.mapping import load_mapper, text_label_vector
    from paramcad.semantics.plots import plot_score_vs_parameter

    mapper = load_mapper()
    panels = []
    for label, p in (("large part", "length"), ("thin-walled", "thickness"), ("highly curved", "curvature"),
                     ("collar curve", "curvature"), ("structural support", "local_thickness"),
                     ("symmetrical structure", "symmetry")):
        i, k = LABEL_NAMES.index(label), PARAMETER_NAMES.index(p)
        xs = np.linspace(0, 1, 41)
        ys = []
        for s in xs:
            v = text_label_vector([], mapper=mapper)
            v[i] = s
            ys.append(mapper.map(v, None, active=[label] if s >= 0.5 else []).values[p])
        panels.append({"label": label, "parameter": p, "unit": PARAMETER_UNITS[p], "scatter_x": probs[:, i],
                       "scatter_y": params[:, k], "curve_x": xs, "curve_y": ys})
    return plot_score_vs_parameter(panels, out, title="semantic score vs mapped parameter (Figure 2b)")


def run_semantics_benchmark(data: str | Path, out: str | Path, split: str = "test", primitive_parts: int = 3,
                            features_cache: str | Path | None = None) -> dict[str, Any]:
    """Evaluate the shipped classifier and mapping on ``split``; write PNGs, JSON and markdown under ``out``."""
    from paramcad.dataset import load
    from paramcad.io.atomic import write_text_atomic
    from paramcad.semantics.classifier import load_classifier
    from paramcad.semantics.mapping import load_mapper, map_labels
    from paramcad.semantics.plots import plot_confusion, plot_histogram
    from paramcad.semantics.train_classifier import feature_table

    out = Path(out)
    ds = load(data).split(split)
    t0 = time.perf_counter()
    table = feature_table(ds, features_cache or out / "features.npz")
    recs = list(ds)
    clf = load_classifier()
    feats = np.stack([table[r.id] for r in recs])
    probs = np.concatenate([clf.predict([r.points for r in recs[i:i + 32]], feats[i:i + 32])
                            for i in range(0, len(recs), 32)])
    t_cls = time.perf_counter() - t0
    truth = np.stack([r.labels for r in recs]).astype(float)
    m = label_metrics(probs, truth)
    cons = consistency(probs, truth)
    plot_confusion(m.pop("confusion"), LABEL_NAMES, out / "confusion.png",
                   title=f"label confusion ({split} split, rows: true, normalised)")
    plot_histogram({"classifier vs target labels": cons}, out / "consistency_hist.png",
                   title=f"semantic consistency ({split} split)", xlabel="cosine similarity")
    params = np.stack([r.params for r in recs])
    mapper = load_mapper()
    hybrid = [map_labels(p, r.category, mapper) for p, r in zip(probs, recs)]
    mapped = np.stack([h.as_array() for h in hybrid])
    learned = np.stack([[h.learned[p] for p in PARAMETER_NAMES] for h in hybrid])
    mae_learned = np.abs(learned - params).mean(0)
    inside = np.mean([[bounds_for(r.category)[p].contains(v) for p, v in zip(PARAMETER_NAMES, row)]
                      for row, r in zip(mapped, recs)])
    mae = np.abs(mapped - params).mean(0)
    _figure2b(probs, params, out / "figure2b_score_vs_parameter.png")
    onehot = {n: map_labels(np.eye(len(LABEL_NAMES))[LABEL_NAMES.index(n)], None, mapper).values
              for n in ("collar curve", "structural support")}

    per = m["per_label"]
    rows = [[n, per[n]["support"], per[n]["accuracy"], per[n]["precision"], per[n]["recall"], per[n]["f1"]]
            for n in LABEL_NAMES]
    sections = [
        f"Classifier on the {split} split ({len(recs)} parts, 2,048-point clouds, 4 votes of 1,024 points): "
        f"overall accuracy **{m['overall_accuracy']:.3f}** (target ≥ 0.87), \"symmetrical structure\" "
        f"**{per['symmetrical structure']['accuracy']:.3f}** (target ≥ 0.95), exact match {m['exact_match']:.3f}, "
        f"micro F1 {m['micro_f1']:.3f}, macro F1 {m['macro_f1']:.3f}; semantic consistency mean {cons.mean():.3f} "
        f"(median {np.median(cons):.3f}); {t_cls:.1f} s for features + classification.",
        "Figure 7a labels:\n\n" + _md(["label", "support", "accuracy", "precision", "recall", "F1"],
                                      [r for r in rows if r[0] in FIGURE7_LABELS]),
        "All 50 labels:\n\n" + _md(["label", "support", "accuracy", "precision", "recall", "F1"], rows),
        "Mapping from the predicted probabilities against the measured parameters (MAE; learned: the MLP "
        "alone, hybrid: after the labels' analytic ranges):\n\n" + _md(
            ["parameter", "learned MAE", "hybrid MAE", "unit"],
            [[p, float(a), float(b), PARAMETER_UNITS[p] or "–"] for p, a, b in zip(PARAMETER_NAMES, mae_learned, mae)])
        + f"\n\nShare of mapped values inside the category bounds: {inside:.3f}. Paper examples (one-hot input): "
        + "; ".join(f"{n}: " + ", ".join(f"{k} {v:.3g}" for k, v in vals.items()) for n, vals in onehot.items()),
    ]
    prim = None
    if primitive_parts > 0:
        prim = primitive_table(primitive_parts)
        sections.append(f"Primitive detection on {prim['parts']} family parts (seeds outside the dataset), "
                        f"exact B-Rep truth:\n\n" + prim["markdown"])
        sections.append("Blend (fillet) radii on the same parts: circle fits of the section between two detected "
                        "primitives and detected cylinders tangent to two planes (``paramcad.semantics.blends``), "
                        f"against the B-Rep faces whose radius is a blend parameter (>= {BLEND_MIN_POINTS} points):"
                        "\n\n" + prim["blend_markdown"])
    md = "\n\n".join(sections) + "\n"
    result = {"split": split, "parts": len(recs), "metrics": m, "consistency_mean": float(cons.mean()),
              "mapping_mae": dict(zip(PARAMETER_NAMES, map(float, mae))),
              "mapping_mae_learned": dict(zip(PARAMETER_NAMES, map(float, mae_learned))), "mapping_inside_bounds": float(inside),
              "paper_examples": onehot, "primitives": prim["raw"] if prim else None, "markdown": md}
    write_text_atomic(out / "semantics.md", md)
    write_text_atomic(out / "semantics.json", json.dumps({k: v for k, v in result.items() if k != "markdown"},
                                                         indent=1, default=float))
    return result


def register(bsub: argparse._SubParsersAction) -> None:
    from paramcad.cli_semantics import _cmd_eval, add_eval_arguments

    s = bsub.add_parser("semantics", help="label classifier, semantics->parameters mapping, primitive detection")
    add_eval_arguments(s)
    s.set_defaults(func=_cmd_eval)
