"""Tables about a built dataset: label frequencies, parameter ranges, and the
agreement of the point-cloud measurement with the exact B-Rep one."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from paramcad.dataset.records import Dataset
from paramcad.spec.labels import LABEL_NAMES
from paramcad.spec.params import PARAMETER_NAMES, PARAMETER_UNITS, bounds_for

__all__ = ["AgreementRow", "label_frequency", "parameter_ranges", "parameter_agreement", "markdown_table"]


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def label_frequency(ds: Dataset) -> dict[str, int]:
    """Parts carrying each label, in dictionary order (from the manifest)."""
    freq = ds.manifest["label_frequency"]
    return {n: int(freq.get(n, 0)) for n in LABEL_NAMES}


def parameter_ranges(ds: Dataset) -> dict[str, dict[str, tuple[float, float, float, float]]]:
    """category -> parameter -> (min, median, max, share inside the category bound)."""
    by_cat: dict[str, list[np.ndarray]] = defaultdict(list)
    for rec in ds:
        by_cat[rec.category].append(rec.params)
    out: dict[str, dict[str, tuple[float, float, float, float]]] = {}
    for cat, rows in by_cat.items():
        arr = np.stack(rows)
        bounds = bounds_for(cat)
        out[cat] = {}
        for k, name in enumerate(PARAMETER_NAMES):
            col = arr[:, k]
            b = bounds[name]
            inside = float(np.mean((col >= b.lower) & (col <= b.upper)))
            out[cat][name] = (float(col.min()), float(np.median(col)), float(col.max()), inside)
    return out


@dataclass(frozen=True)
class AgreementRow:
    """|cloud estimate - exact B-Rep value| for one parameter over a group of parts."""

    group: str
    parameter: str
    n: int
    mean_abs: float
    max_abs: float
    mean_rel: float
    bias: float


# Relative errors divide by max(|exact|, floor): flat parts have curvature ~0,
# where a relative error means nothing; 0.01 mm^-1 is the paper's lower bound.
REL_FLOOR = {"curvature": 0.01}


def parameter_agreement(ds: Dataset, limit_per_family: int | None = None) -> list[AgreementRow]:
    """Compare ``measure_points`` on each part's base cloud with its stored
    exact (B-Rep) parameters; rows per family and for all parts. ``mean_rel``
    is mean |err| / max(|exact|, REL_FLOOR) (floor 1e-9 unless listed)."""
    from paramcad.measure import measure_points

    errs: dict[str, list[np.ndarray]] = defaultdict(list)
    exact: dict[str, list[np.ndarray]] = defaultdict(list)
    seen: dict[str, int] = defaultdict(int)
    for rec in ds:
        if limit_per_family is not None and seen[rec.family] >= limit_per_family:
            continue
        seen[rec.family] += 1
        est = measure_points(rec.points).to_array()
        for group in (rec.family, "all"):
            errs[group].append(est - rec.params)
            exact[group].append(rec.params)
    rows: list[AgreementRow] = []
    for group in sorted(errs, key=lambda g: (g == "all", g)):
        e, x = np.stack(errs[group]), np.stack(exact[group])
        for k, name in enumerate(PARAMETER_NAMES):
            rel = np.abs(e[:, k]) / np.maximum(np.abs(x[:, k]), REL_FLOOR.get(name, 1e-9))
            rows.append(AgreementRow(group, name, len(e), float(np.abs(e[:, k]).mean()), float(np.abs(e[:, k]).max()),
                                     float(rel.mean()), float(e[:, k].mean())))
    return rows


def agreement_markdown(rows: Sequence[AgreementRow]) -> str:
    return markdown_table(
        ["group", "parameter", "unit", "n", "mean |err|", "max |err|", "mean rel. err", "bias"],
        [(r.group, r.parameter, PARAMETER_UNITS[r.parameter], r.n, f"{r.mean_abs:.4g}", f"{r.max_abs:.4g}",
          f"{100 * r.mean_rel:.1f}%", f"{r.bias:+.3g}") for r in rows],
    )
