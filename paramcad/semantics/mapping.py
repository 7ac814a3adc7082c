"""Semantics -> parameters: the paper's hybrid of an MLP and analytic ranges.

Paper section II.B.2. The label probabilities s in [0, 1]^50 map to the six
parameters c in two steps:

1. Learned (Formula 5): a three-layer MLP, 50 -> 128 -> 128 -> 6, outputs the
   parameters normalised by ``NORMALISATION`` (length / 500, curvature x 100,
   ...). Trained (``train_mapping.py``) with the L2 loss plus the boundary
   loss of Formula 6, ||clip(c, l, u) - c||^2, so its outputs stay inside the
   design bounds.
2. Analytic: a label that is on (s >= 0.5) and whose definition fixes a
   parameter range (``param_ranges``: "thin-walled" -> thickness <= 2.5 mm)
   or for which the paper gives one (``paper_ranges``: "collar curve" ->
   curvature 0.35 +- 0.05 mm^-1, length 320 +- 20 mm; "structural support" ->
   length >= 150 mm, local thickness >= 6 mm, symmetry >= 0.85) clips the
   MLP's value into that range; where the paper states a centre and a
   tolerance ("0.35 +- 0.05": both ends inside the design bounds) a value
   outside the range goes to the centre. Labels are applied in order of falling
   probability; a range that cannot be met together with the ones already
   applied is skipped and reported in ``MappedParameters.conflicts``.
   Last, every value is clipped into ``bounds_for(category)``.

Inference here is numpy only (the parser uses it without torch).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from paramcad.errors import FileFormatError, LabelError
from paramcad.spec.labels import CONTRADICTIONS, LABEL_NAMES, LABELS, label_index
from paramcad.spec.params import PAPER_BOUNDS, PARAMETER_NAMES, Bound, bounds_for, normalisation_vector
from paramcad.semantics.weights import WEIGHTS_ROOT, load_weights

__all__ = [
    "MAPPING_KIND",
    "DEFAULT_MAPPING_DIR",
    "MappedParameters",
    "SemanticMapper",
    "label_ranges",
    "bound_arrays",
    "load_mapper",
    "map_labels",
    "text_label_vector",
    "mapped_parameters_for_text",
]

MAPPING_KIND = "paramcad.semantics.mapping"
DEFAULT_MAPPING_DIR = WEIGHTS_ROOT / "mapping"
_ON = 0.5  # a label is "on" at this probability


def label_ranges(name: str) -> dict[str, Bound]:
    """The parameter ranges a label imposes: its definition's, narrowed by the paper's."""
    lab = LABELS[label_index(name)]
    out: dict[str, Bound] = dict(lab.param_ranges)
    for p, b in lab.paper_ranges.items():
        if p in out:
            out[p] = Bound(max(out[p].lower, b.lower), min(out[p].upper, b.upper))
        else:
            out[p] = b
    return out


def bound_arrays(category: str | None) -> tuple[np.ndarray, np.ndarray]:
    """(6,), (6,) lower and upper bounds of ``category`` in parameter units."""
    b = bounds_for(category)
    return (np.array([b[p].lower for p in PARAMETER_NAMES]), np.array([b[p].upper for p in PARAMETER_NAMES]))


@dataclass(frozen=True)
class MappedParameters:
    """Result of the hybrid mapping.

    values : the six parameters, by name, in their units (after step 2).
    learned : the MLP's values before the analytic ranges (step 1).
    applied : (label, parameter) pairs whose range moved or bounded a value.
    conflicts : (label, parameter) ranges skipped because they could not be met.
    """

    values: Mapping[str, float]
    learned: Mapping[str, float]
    applied: tuple[tuple[str, str], ...] = ()
    conflicts: tuple[tuple[str, str], ...] = field(default=())

    def as_array(self) -> np.ndarray:
        return np.array([self.values[p] for p in PARAMETER_NAMES])


@dataclass(frozen=True)
class SemanticMapper:
    """The MLP of step 1 as numpy arrays, plus the label priors used for text.

    weights : [(W (out, in), b (out,)), ...] three layers, ReLU between.
    prior : (50,) share of training parts carrying each label;
    category_prior : category -> (50,) the same per category.
    """

    weights: tuple[tuple[np.ndarray, np.ndarray], ...]
    prior: np.ndarray
    category_prior: Mapping[str, np.ndarray]
    config: Mapping[str, object] = field(default_factory=dict)

    def mlp(self, probs: np.ndarray) -> np.ndarray:
        """(B, 50) probabilities -> (B, 6) parameters in their units (step 1)."""
        h = np.asarray(probs, dtype=np.float64)
        for i, (w, b) in enumerate(self.weights):
            h = h @ w.T.astype(np.float64) + b.astype(np.float64)
            if i < len(self.weights) - 1:
                h = np.maximum(h, 0.0)
        return h / normalisation_vector()

    def map(self, probs: Iterable[float], category: str | None = None,
            active: Iterable[str] | None = None) -> MappedParameters:
        """Hybrid mapping of one (50,) probability vector (steps 1 and 2).

        active : the labels whose ranges apply (default: those with
        probability >= 0.5); the parser passes the requested labels, so a
        prior share above 0.5 does not impose a range nobody asked for.
        """
        s = np.asarray(list(probs) if not isinstance(probs, np.ndarray) else probs, dtype=np.float64).reshape(-1)
        if s.shape != (len(LABEL_NAMES),) or not np.isfinite(s).all() or (s < 0).any() or (s > 1).any():
            raise LabelError(f"label probabilities must be {len(LABEL_NAMES)} finite values in [0, 1], got shape {s.shape}")
        learned = self.mlp(s[None])[0]
        lo, hi = bound_arrays(category)
        lo, hi = lo.copy(), hi.copy()
        applied: list[tuple[str, str]] = []
        conflicts: list[tuple[str, str]] = []
        centre: dict[int, float] = {}
        on = None if active is None else {LABEL_NAMES[label_index(n)] for n in active}
        for i in np.argsort(-s, kind="stable"):
            if (on is None and s[i] < _ON) or (on is not None and LABEL_NAMES[i] not in on):
                continue
            for p, b in label_ranges(LABEL_NAMES[i]).items():
                k = PARAMETER_NAMES.index(p)
                new_lo, new_hi = max(lo[k], b.lower), min(hi[k], b.upper)
                if new_lo > new_hi:
                    conflicts.append((LABEL_NAMES[i], p))
                    continue
                if (new_lo, new_hi) != (lo[k], hi[k]):
                    applied.append((LABEL_NAMES[i], p))
                lo[k], hi[k] = new_lo, new_hi
                paper = LABELS[i].paper_ranges.get(p)
                if paper is not None and _is_tolerance(p, paper) and k not in centre:
                    centre[k] = 0.5 * (paper.lower + paper.upper)
        values = np.clip(learned, lo, hi)
        for k, c in centre.items():
            if not (lo[k] <= learned[k] <= hi[k]) and lo[k] <= c <= hi[k]:
                values[k] = c
        return MappedParameters(
            values={p: float(v) for p, v in zip(PARAMETER_NAMES, values)},
            learned={p: float(v) for p, v in zip(PARAMETER_NAMES, learned)},
            applied=tuple(applied), conflicts=tuple(conflicts))


def _is_tolerance(p: str, b: Bound) -> bool:
    """A paper range of the form centre +- tolerance (neither end on a design bound)."""
    return PAPER_BOUNDS[p].lower < b.lower and b.upper < PAPER_BOUNDS[p].upper


def _mapper_from(arrays: Mapping[str, np.ndarray], config: Mapping[str, object]) -> SemanticMapper:
    layers = int(config.get("layers", 3))  # type: ignore[arg-type]
    try:
        weights = tuple((arrays[f"layer{i}.weight"], arrays[f"layer{i}.bias"]) for i in range(layers))
        prior = arrays["prior"]
        cats = {str(c): arrays[f"prior.{c}"] for c in config.get("categories", [])}  # type: ignore[union-attr]
    except KeyError as exc:
        raise FileFormatError(f"mapping weights: missing array {exc}") from None
    if weights[0][0].shape[1] != len(LABEL_NAMES) or weights[-1][0].shape[0] != len(PARAMETER_NAMES):
        raise FileFormatError(f"mapping weights: layers map {weights[0][0].shape[1]} -> {weights[-1][0].shape[0]}, "
                              f"expected {len(LABEL_NAMES)} -> {len(PARAMETER_NAMES)}")
    return SemanticMapper(weights, prior, cats, dict(config))


def load_mapper(directory: str | Path | None = None) -> SemanticMapper:
    """The mapping in ``directory`` (default: the shipped one); FileFormatError if bad."""
    if directory is None:
        return _default_mapper()
    return _mapper_from(*load_weights(directory, MAPPING_KIND))


@functools.lru_cache(maxsize=1)
def _default_mapper() -> SemanticMapper:
    return _mapper_from(*load_weights(DEFAULT_MAPPING_DIR, MAPPING_KIND))


def map_labels(probs: Iterable[float], category: str | None = None,
               mapper: SemanticMapper | None = None) -> MappedParameters:
    """Hybrid mapping of 50 label probabilities with the shipped (or given) mapper."""
    return (mapper or load_mapper()).map(probs, category)


def text_label_vector(labels: Iterable[str], excluded: Iterable[str] = (), category: str | None = None,
                      mapper: SemanticMapper | None = None) -> np.ndarray:
    """(50,) probabilities for a request in words.

    Requested labels 1, excluded ones 0, the other side of a requested
    label's contradiction 0, every other label its prior share of training
    parts (of ``category`` when given): the mapping then gives the expected
    parameters of parts that carry the requested labels.
    """
    m = mapper or load_mapper()
    v = np.array(m.category_prior.get(category, m.prior) if category else m.prior, dtype=np.float64)
    on = {LABEL_NAMES[label_index(n)] for n in labels}
    off = {LABEL_NAMES[label_index(n)] for n in excluded}
    for a, b in CONTRADICTIONS:
        if a in on:
            off.add(b)
        if b in on:
            off.add(a)
    for n in off:
        v[label_index(n)] = 0.0
    for n in on:
        v[label_index(n)] = 1.0
    return v


def mapped_parameters_for_text(labels: Iterable[str], excluded: Iterable[str] = (),
                               category: str | None = None) -> MappedParameters | None:
    """The hybrid mapping of a parsed request; None when no mapping weights are shipped."""
    if not (DEFAULT_MAPPING_DIR / "config.json").is_file():
        return None
    mapper = load_mapper()
    labels = tuple(labels)
    return mapper.map(text_label_vector(labels, excluded, category, mapper), category, active=labels)
