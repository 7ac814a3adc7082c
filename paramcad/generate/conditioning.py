"""The condition of the denoiser: parameters (any subset), category, labels.

Paper section II.C.1: the parameter vector c in R^6 (PARAMETER_NAMES order) is
normalised by NORMALISATION (length / 500, curvature x 100, thickness / 10,
...) before it enters the network. A ``Condition`` is a batch of such
requests, each with a presence mask, so any subset of the six parameters,
no category, or no labels is a valid request; the null condition (nothing
given) is the unconditional branch of classifier-free guidance.

All tensors are batch-first:

* ``params`` : (B, 6) float32, normalised values, 0 where not given
* ``param_mask`` : (B, 6) bool, True where given
* ``category`` : (B,) long, index into CATEGORIES, ``NO_CATEGORY`` (3) for none
* ``labels`` : (B, 50) float32 multi-hot in LABEL_NAMES order
* ``label_mask`` : (B,) bool, True where labels were given (an empty label
  set counts as "not given")
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import torch

from paramcad.errors import SpecError
from paramcad.spec.labels import LABEL_NAMES, labels_to_vector
from paramcad.spec.params import CATEGORIES, PARAMETER_NAMES, ParameterVector, normalisation_vector

__all__ = ["Condition", "NO_CATEGORY", "N_PARAMS", "N_LABELS", "normalise_params", "denormalise_params"]

N_PARAMS = len(PARAMETER_NAMES)
N_LABELS = len(LABEL_NAMES)
NO_CATEGORY = len(CATEGORIES)  # index of the "none" category embedding


def normalise_params(raw: torch.Tensor) -> torch.Tensor:
    """(..., 6) raw units (mm, mm^-1, -, cm^3, mm) -> scaled by NORMALISATION."""
    return raw * torch.as_tensor(normalisation_vector(), dtype=raw.dtype, device=raw.device)


def denormalise_params(norm: torch.Tensor) -> torch.Tensor:
    """Inverse of ``normalise_params``."""
    return norm / torch.as_tensor(normalisation_vector(), dtype=norm.dtype, device=norm.device)


def _category_index(c: Any) -> int:
    if c is None:
        return NO_CATEGORY
    if isinstance(c, str):
        if c not in CATEGORIES:
            raise SpecError(f"unknown category {c!r}; expected one of {CATEGORIES} or None")
        return CATEGORIES.index(c)
    if isinstance(c, (int, np.integer)) and not isinstance(c, bool) and 0 <= int(c) <= NO_CATEGORY:
        return int(c)
    raise SpecError(f"category must be a name in {CATEGORIES}, an index 0..{NO_CATEGORY} or None, got {c!r}")


@dataclass(frozen=True)
class Condition:
    """A batch of conditions (see the module docstring for shapes)."""

    params: torch.Tensor
    param_mask: torch.Tensor
    category: torch.Tensor
    labels: torch.Tensor
    label_mask: torch.Tensor

    def __post_init__(self) -> None:
        p, m, c, lab, lm = self.params, self.param_mask, self.category, self.labels, self.label_mask
        for name, x in (("params", p), ("param_mask", m), ("category", c), ("labels", lab), ("label_mask", lm)):
            if not isinstance(x, torch.Tensor):
                raise SpecError(f"Condition.{name} must be a torch.Tensor, got {type(x).__name__}")
        if p.ndim != 2 or p.shape[1] != N_PARAMS or not p.dtype.is_floating_point:
            raise SpecError(f"Condition.params must be (B, {N_PARAMS}) float, got {tuple(p.shape)} {p.dtype}")
        B = p.shape[0]
        if m.shape != (B, N_PARAMS) or m.dtype != torch.bool:
            raise SpecError(f"Condition.param_mask must be ({B}, {N_PARAMS}) bool, got {tuple(m.shape)} {m.dtype}")
        if c.shape != (B,) or c.dtype != torch.long:
            raise SpecError(f"Condition.category must be ({B},) long, got {tuple(c.shape)} {c.dtype}")
        if B and (int(c.min()) < 0 or int(c.max()) > NO_CATEGORY):
            raise SpecError(f"Condition.category entries must be in [0, {NO_CATEGORY}]")
        if lab.shape != (B, N_LABELS) or not lab.dtype.is_floating_point:
            raise SpecError(f"Condition.labels must be ({B}, {N_LABELS}) float, got {tuple(lab.shape)} {lab.dtype}")
        if lm.shape != (B,) or lm.dtype != torch.bool:
            raise SpecError(f"Condition.label_mask must be ({B},) bool, got {tuple(lm.shape)} {lm.dtype}")
        if not bool(torch.isfinite(p[m]).all()):
            raise SpecError("Condition.params must be finite where param_mask is True")

    # -- construction -------------------------------------------------------
    @classmethod
    def null(cls, batch_size: int, device: torch.device | str | None = None) -> "Condition":
        """Nothing given: the unconditional branch of classifier-free guidance."""
        return cls(
            params=torch.zeros(batch_size, N_PARAMS, device=device),
            param_mask=torch.zeros(batch_size, N_PARAMS, dtype=torch.bool, device=device),
            category=torch.full((batch_size,), NO_CATEGORY, dtype=torch.long, device=device),
            labels=torch.zeros(batch_size, N_LABELS, device=device),
            label_mask=torch.zeros(batch_size, dtype=torch.bool, device=device),
        )

    @classmethod
    def from_raw(
        cls,
        params: Any,
        category: Sequence[Any] | None = None,
        labels: Any = None,
    ) -> "Condition":
        """From raw parameter values.

        params : (B, 6) array-like in raw units, NaN where not given.
        category : B names / indices / None, or None for "none" everywhere.
        labels : (B, 50) multi-hot, or B iterables of label names, or None.
        """
        raw = torch.as_tensor(np.asarray(params, dtype=np.float64))
        if raw.ndim != 2 or raw.shape[1] != N_PARAMS:
            raise SpecError(f"params must be (B, {N_PARAMS}) in PARAMETER_NAMES order, got {tuple(raw.shape)}")
        B = raw.shape[0]
        mask = ~torch.isnan(raw)
        if bool(torch.isinf(raw).any()):
            raise SpecError("params must be finite or NaN (not given)")
        norm = torch.where(mask, normalise_params(raw), torch.zeros_like(raw)).to(torch.float32)
        cats = [NO_CATEGORY] * B if category is None else [_category_index(c) for c in category]
        if len(cats) != B:
            raise SpecError(f"category has {len(cats)} entries for a batch of {B}")
        lab, lmask = cls._labels(labels, B)
        return cls(norm, mask, torch.tensor(cats, dtype=torch.long), lab, lmask)

    @staticmethod
    def _labels(labels: Any, B: int) -> tuple[torch.Tensor, torch.Tensor]:
        if labels is None:
            return torch.zeros(B, N_LABELS), torch.zeros(B, dtype=torch.bool)
        if isinstance(labels, (np.ndarray, torch.Tensor)):
            arr = torch.as_tensor(np.asarray(labels, dtype=np.float32))
            if arr.shape != (B, N_LABELS):
                raise SpecError(f"labels must be ({B}, {N_LABELS}), got {tuple(arr.shape)}")
            return arr, arr.sum(dim=1) > 0
        rows = list(labels)
        if len(rows) != B:
            raise SpecError(f"labels has {len(rows)} entries for a batch of {B}")
        vecs = [labels_to_vector(() if r is None else ([r] if isinstance(r, str) else r)) for r in rows]
        arr = torch.as_tensor(np.stack(vecs).astype(np.float32))
        return arr, arr.sum(dim=1) > 0

    @classmethod
    def from_specs(cls, specs: Iterable[Any]) -> "Condition":
        """From DesignSpec or ParameterVector objects, or mappings {name: raw value}."""
        rows, cats, labs = [], [], []
        for s in specs:
            if isinstance(s, ParameterVector):
                pv, cat, lab = s, s.category, ()
            elif isinstance(getattr(s, "params", None), ParameterVector):  # DesignSpec
                pv, cat, lab = s.params, s.category, tuple(s.labels)
            elif isinstance(s, Mapping):
                pv, cat, lab = ParameterVector.from_dict(s), None, ()
            else:
                raise SpecError(f"cannot make a condition from {type(s).__name__}")
            rows.append(pv.to_array())
            cats.append(cat)
            labs.append(lab)
        if not rows:
            raise SpecError("no conditions given")
        return cls.from_raw(np.stack(rows), cats, labs)

    # -- batch operations ---------------------------------------------------
    @property
    def batch_size(self) -> int:
        return int(self.params.shape[0])

    def to(self, device: torch.device | str) -> "Condition":
        return Condition(*(x.to(device) for x in self._fields()))

    def _fields(self) -> tuple[torch.Tensor, ...]:
        return (self.params, self.param_mask, self.category, self.labels, self.label_mask)

    def __getitem__(self, idx: int | slice | torch.Tensor) -> "Condition":
        """Rows ``idx`` (an int keeps a batch of one)."""
        if isinstance(idx, int):
            idx = slice(idx, idx + 1 if idx != -1 else None)
        return Condition(*(x[idx] for x in self._fields()))

    def null_like(self) -> "Condition":
        return Condition.null(self.batch_size, device=self.params.device)

    def repeat_interleave(self, k: int) -> "Condition":
        """Each row repeated k times (e.g. k samples per request)."""
        return Condition(*(x.repeat_interleave(k, dim=0) for x in self._fields()))

    @staticmethod
    def cat(conds: Sequence["Condition"]) -> "Condition":
        return Condition(*(torch.cat(xs, dim=0) for xs in zip(*(c._fields() for c in conds))))

    def where(self, keep: torch.Tensor) -> "Condition":
        """Rows where ``keep`` (B,) bool is False become the null condition."""
        if keep.shape != (self.batch_size,) or keep.dtype != torch.bool:
            raise SpecError(f"keep must be ({self.batch_size},) bool, got {tuple(keep.shape)} {keep.dtype}")
        null = self.null_like()
        k2 = keep[:, None]
        return Condition(
            torch.where(k2, self.params, null.params),
            self.param_mask & k2,
            torch.where(keep, self.category, null.category),
            torch.where(k2, self.labels, null.labels),
            self.label_mask & keep,
        )

    def drop(
        self,
        p_all: float = 0.1,
        p_param: float = 0.3,
        p_category: float = 0.3,
        p_labels: float = 0.3,
        generator: torch.Generator | None = None,
    ) -> "Condition":
        """Condition dropout for training (classifier-free guidance with partial conditions).

        Each row is made fully null with probability ``p_all``; otherwise each
        given parameter is hidden with ``p_param``, the category with
        ``p_category`` and the labels with ``p_labels``, independently, so the
        network sees every subset of the condition during training.
        """
        for name, p in (("p_all", p_all), ("p_param", p_param), ("p_category", p_category), ("p_labels", p_labels)):
            if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0 and not math.isnan(p)):
                raise SpecError(f"{name} must be a probability in [0, 1], got {p!r}")
        B = self.batch_size

        def u(*shape: int) -> torch.Tensor:
            return torch.rand(*shape, generator=generator)

        keep_all = (u(B) >= p_all).to(self.params.device)
        keep_p = (u(B, N_PARAMS) >= p_param).to(self.params.device) & keep_all[:, None]
        keep_c = (u(B) >= p_category).to(self.params.device) & keep_all
        keep_l = (u(B) >= p_labels).to(self.params.device) & keep_all
        mask = self.param_mask & keep_p
        return Condition(
            torch.where(mask, self.params, torch.zeros_like(self.params)),
            mask,
            torch.where(keep_c, self.category, torch.full_like(self.category, NO_CATEGORY)),
            torch.where(keep_l[:, None], self.labels, torch.zeros_like(self.labels)),
            self.label_mask & keep_l,
        )

    def target_raw(self) -> torch.Tensor:
        """(B, 6) the given parameters in raw units, NaN where not given."""
        raw = denormalise_params(self.params.to(torch.float64))
        return torch.where(self.param_mask, raw, torch.full_like(raw, math.nan))
