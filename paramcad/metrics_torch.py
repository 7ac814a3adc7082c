"""Differentiable Chamfer distances in torch, for training losses.

Same forms as :func:`paramcad.metrics.chamfer` (read its docstring):

* default, mean-L2, mm: ``1/2 * (mean_a min_b |a - b| + mean_b min_a |b - a|)``;
* ``squared=True``, paper Formula 3, mm^2:
  ``mean_a min_b |a - b|^2 + mean_b min_a |b - a|^2``.

Method: the nearest neighbours are found without gradient, then the loss is
recomputed from the matched pairs ``|a_i - b_nn(i)|``, so the autograd graph is
O(n + m), never O(n m). The gradient is the usual (sub)gradient of the min:
each point pulls on its current nearest neighbour only. The search is either
``"brute"`` (blocks of at most ``chunk_size`` pairwise distances, any device)
or ``"kdtree"`` (scipy, CPU, float64; ~50x faster at 25,000 points); the
default ``"auto"`` takes the KD-tree for CPU tensors and brute force elsewhere.

For evaluation over many pairs, prefer the KD-tree functions of
:mod:`paramcad.metrics` (faster on CPU and exact in float64).
"""

from __future__ import annotations

import numpy as np
import torch

from paramcad.errors import PointCloudError
from paramcad.metrics import _tree

__all__ = ["DEFAULT_CHUNK", "nearest_indices_torch", "one_sided_distance_torch", "chamfer_torch"]

DEFAULT_CHUNK = 1 << 20
"""Pairwise distances held at once by the brute-force search (1M: 4 MB in float32)."""

_SEARCHES = ("auto", "kdtree", "brute")


def _check(x: object, name: str) -> torch.Tensor:
    if not isinstance(x, torch.Tensor):
        raise PointCloudError(f"{name}: expected a torch.Tensor of shape (n, 3) or (B, n, 3), got {type(x).__name__}")
    if not x.is_floating_point():
        raise PointCloudError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    if x.ndim not in (2, 3) or x.shape[-1] != 3:
        raise PointCloudError(f"{name}: expected shape (n, 3) or (B, n, 3), got {tuple(x.shape)}")
    if x.numel() == 0:
        raise PointCloudError(f"{name}: point cloud is empty (shape {tuple(x.shape)})")
    if not bool(torch.isfinite(x).all()):
        raise PointCloudError(f"{name}: contains non-finite values (NaN or inf)")
    return x


def _pair(a: object, b: object) -> tuple[torch.Tensor, torch.Tensor, bool]:
    """Validate a, b; return them as (B, n, 3), (B, m, 3) and whether they were batched."""
    ta, tb = _check(a, "a"), _check(b, "b")
    if ta.ndim != tb.ndim:
        raise PointCloudError(f"b: a is {ta.ndim}-D {tuple(ta.shape)} but b is {tb.ndim}-D {tuple(tb.shape)}")
    if ta.ndim == 3 and ta.shape[0] != tb.shape[0]:
        raise PointCloudError(f"b: batch size {tb.shape[0]} differs from a's {ta.shape[0]}")
    if ta.dtype != tb.dtype or ta.device != tb.device:
        raise PointCloudError(f"b: dtype/device {tb.dtype}/{tb.device} differ from a's {ta.dtype}/{ta.device}")
    batched = ta.ndim == 3
    return (ta, tb, True) if batched else (ta[None], tb[None], False)


def _chunk(chunk_size: int) -> int:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    return chunk_size


def _search(search: str, device: torch.device) -> str:
    if search not in _SEARCHES:
        raise ValueError(f"search must be one of {_SEARCHES}, got {search!r}")
    if search == "auto":
        return "kdtree" if device.type == "cpu" else "brute"
    return search


@torch.no_grad()
def _nearest(a: torch.Tensor, b: torch.Tensor, chunk_size: int, search: str) -> torch.Tensor:
    """(B, n) index into b of the nearest point of every a; a (B, n, 3), b (B, m, 3)."""
    if _search(search, a.device) == "kdtree":
        an = a.detach().to("cpu", torch.float64).numpy()
        bn = b.detach().to("cpu", torch.float64).numpy()
        idx = np.stack([_tree(bn[i]).query(an[i], k=1)[1] for i in range(len(an))])
        return torch.from_numpy(idx.astype(np.int64)).to(a.device)
    return _nearest_brute(a, b, chunk_size)


@torch.no_grad()
def _nearest_brute(a: torch.Tensor, b: torch.Tensor, chunk_size: int) -> torch.Tensor:
    bsz, n, m = a.shape[0], a.shape[1], b.shape[1]
    centre = torch.cat([a, b], dim=1).mean(dim=1, keepdim=True)  # less cancellation in |a|^2+|b|^2-2ab
    a, b = a - centre, b - centre
    a2, b2 = (a * a).sum(-1), (b * b).sum(-1)
    bt = b.transpose(1, 2)
    cols = min(m, max(1, chunk_size // bsz))
    rows = max(1, chunk_size // (bsz * cols))
    out = torch.empty((bsz, n), dtype=torch.long, device=a.device)
    for r0 in range(0, n, rows):
        ar, ar2 = a[:, r0 : r0 + rows], a2[:, r0 : r0 + rows, None]
        best = torch.full(ar2.shape[:2], float("inf"), dtype=a.dtype, device=a.device)
        best_i = torch.zeros(ar2.shape[:2], dtype=torch.long, device=a.device)
        for c0 in range(0, m, cols):
            # squared distances of one (rows x cols) block: |a|^2 + |b|^2 - 2 a.b
            d = torch.baddbmm(ar2 + b2[:, None, c0 : c0 + cols], ar, bt[:, :, c0 : c0 + cols], alpha=-2.0)
            v, i = d.min(dim=-1)
            upd = v < best
            best = torch.where(upd, v, best)
            best_i = torch.where(upd, i + c0, best_i)
        out[:, r0 : r0 + rows] = best_i
    return out


def nearest_indices_torch(
    a: torch.Tensor, b: torch.Tensor, chunk_size: int = DEFAULT_CHUNK, search: str = "auto"
) -> torch.Tensor:
    """Index of the nearest point of ``b`` for every point of ``a`` (no gradient).

    a : (n, 3) or (B, n, 3) float tensor, mm; b : (m, 3) or (B, m, 3), same dtype/device.
    Returns (n,) or (B, n) int64. ``search``: "auto", "kdtree" or "brute" (see module doc).
    """
    ta, tb, batched = _pair(a, b)
    idx = _nearest(ta.detach(), tb.detach(), _chunk(chunk_size), search)
    return idx if batched else idx[0]


def _matched_sqdist(a: torch.Tensor, b: torch.Tensor, chunk_size: int, search: str) -> torch.Tensor:
    idx = _nearest(a.detach(), b.detach(), chunk_size, search)
    nb = torch.gather(b, 1, idx[..., None].expand(-1, -1, 3))
    diff = a - nb
    return (diff * diff).sum(-1)


def _safe_sqrt(sq: torch.Tensor) -> torch.Tensor:
    """sqrt with gradient 0 (a subgradient of |x|) at 0 instead of NaN."""
    pos = sq > 0
    return torch.where(pos, torch.where(pos, sq, torch.ones_like(sq)).sqrt(), torch.zeros_like(sq))


def one_sided_distance_torch(
    a: torch.Tensor,
    b: torch.Tensor,
    squared: bool = False,
    chunk_size: int = DEFAULT_CHUNK,
    search: str = "auto",
) -> torch.Tensor:
    """Differentiable distance from every point of ``a`` to its nearest point of ``b``.

    a : (n, 3) or (B, n, 3) float tensor, mm; b : (m, 3) or (B, m, 3), same dtype/device.
    Returns (n,) or (B, n), mm (mm^2 with ``squared=True``).
    """
    ta, tb, batched = _pair(a, b)
    sq = _matched_sqdist(ta, tb, _chunk(chunk_size), search)
    d = sq if squared else _safe_sqrt(sq)
    return d if batched else d[0]


def chamfer_torch(
    a: torch.Tensor,
    b: torch.Tensor,
    squared: bool = False,
    chunk_size: int = DEFAULT_CHUNK,
    search: str = "auto",
) -> torch.Tensor:
    """Differentiable symmetric Chamfer distance (same forms as ``metrics.chamfer``).

    Parameters
    ----------
    a : (n, 3) or (B, n, 3) float tensor, mm
    b : (m, 3) or (B, m, 3) float tensor, mm, same dtype, device and batch size
    squared : bool
        ``False``: ``1/2 * (mean_a min_b |a - b| + mean_b min_a |b - a|)``, mm
        (average of the two one-sided means). ``True``: paper Formula 3,
        ``mean_a min_b |a - b|^2 + mean_b min_a |b - a|^2``, mm^2 (sum).
    chunk_size : int
        Most pairwise distances held at once by the brute-force search.
    search : {"auto", "kdtree", "brute"}
        Nearest-neighbour search (module doc); the result is the same up to ties.

    Returns
    -------
    () tensor for unbatched input, (B,) for batched; differentiable in a and b.
    """
    ta, tb, batched = _pair(a, b)
    c = _chunk(chunk_size)
    sq_ab, sq_ba = _matched_sqdist(ta, tb, c, search), _matched_sqdist(tb, ta, c, search)
    if squared:
        cd = sq_ab.mean(-1) + sq_ba.mean(-1)
    else:
        cd = 0.5 * (_safe_sqrt(sq_ab).mean(-1) + _safe_sqrt(sq_ba).mean(-1))
    return cd if batched else cd[0]
