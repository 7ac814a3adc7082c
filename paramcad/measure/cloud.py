"""The six parameters of a bare point cloud, differentiable in torch.

``measure_cloud(points)`` is the g(.) of the paper's consistency loss (section
II.C.2, Formula 8): points only, no normals (optional ``normals`` are used for
the volume only). Every output is a differentiable function of the
coordinates. Discrete choices -- k-nearest-neighbour sets, the skin labels of
the two-sheet fit, which fits count as creases, the order of samples in a
quantile -- carry no gradient. With ``config.cloud_straight_through`` (default)
the auxiliary frames also carry none: principal axes, local normals, refined
mirror planes, the neighbours' fitted surfaces in the mirror distance and the
edge weights of the area. The gradient is then that of the parameters with
those frames held fixed (the paper's straight-through treatment, and stable
where eigenvalues are nearly equal); with the flag off every continuous
dependency is differentiated (``torch.autograd.gradcheck`` passes on it).

Per point, on its ``cloud_k_fit`` nearest neighbours (a neighbourhood wider than
the wall, so it holds both skins of a thin wall) and in their PCA frame, the
*two-sheet quadric* w = Q(u, v) + s_j (h + eta . (u^2, uv, v^2)) is fitted
by linear least squares, s_j = +/-1 being the skin of neighbour j (labels from
the sign of w_j - Q, refitted ``cloud_sheet_iters`` times). Q is the
mid-surface (its curvature at the point gives curvature), 2 |h| the wall
thickness; eta lets the two skins of a curved wall differ in curvature. A fit
whose RMS residual is large relative to the neighbourhood size straddles a
crease or a plate edge: it is dropped from the curvature, and enters the
thickness statistics corrected for its residual and down-weighted.

Modules: ``cloud_sheet`` (the per-point fit and thickness field),
``cloud_symmetry`` (mirror planes), this one (frame, volume, the measurement).
Definitions and measured accuracy: docs/parameters.md. All lengths mm.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import torch

from paramcad.errors import PointCloudError
from paramcad.measure.cloud_sheet import (_band_mean, _crease_corrected, _sg, _tangent_basis, cloud_fields,
                                          cloud_neighbours)
from paramcad.measure.cloud_symmetry import _symmetry, _tracked_symmetry
from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig, Measurement
from paramcad.measure.mesh import mirror_plane_normals, resolve_degenerate_axes
from paramcad.spec.params import PARAMETER_NAMES

__all__ = ["measure_cloud", "measure_points", "cloud_fields", "TrackedMeasure"]


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------


def _check_cloud(points: Any, config: MeasureConfig, name: str = "points") -> torch.Tensor:
    if not isinstance(points, torch.Tensor):
        raise PointCloudError(f"{name} must be a torch.Tensor, got {type(points).__name__}")
    if points.ndim not in (2, 3) or points.shape[-1] != 3:
        raise PointCloudError(f"{name} must have shape (N, 3) or (B, N, 3), got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise PointCloudError(f"{name} must be a floating-point tensor, got dtype {points.dtype}")
    if points.ndim == 3 and points.shape[0] == 0:
        raise PointCloudError(f"{name}: empty batch")
    n = points.shape[-2]
    if n < config.cloud_min_points:
        raise PointCloudError(f"{name}: need at least {config.cloud_min_points} points, got {n}")
    if not bool(torch.isfinite(points).all()):
        raise PointCloudError(f"{name} contain NaN or infinite coordinates")
    return points



def _sign_fix(ax: np.ndarray) -> np.ndarray:
    ax = ax.copy()
    for i in range(2):
        j = int(np.argmax(np.abs(ax[i])))
        if ax[i, j] < 0:
            ax[i] = -ax[i]
    ax[2] = np.cross(ax[0], ax[1])
    return ax


# ---------------------------------------------------------------------------
# frame
# ---------------------------------------------------------------------------


def _principal(
    x: torch.Tensor, config: MeasureConfig, f: dict[str, Any] | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Centroid (3,), axes (3, 3) rows (decreasing spread), projections (N, 3) and
    the candidate mirror-plane normals (M, 3) (``mirror_plane_normals``; rows 0-2
    are the axes).

    Centroid and second moment weight each point by the area it stands for,
    rho_k^2 (rho_k = distance to its ``cloud_k_moment``-th neighbour, from the
    fields ``f``; no gradient under ``cloud_straight_through``): a uniform sample's local clusters and gaps then
    cancel, which tilts the axes less (length error on the dataset's parts
    1.0 -> 0.6 mm mean, 7.1 -> 3.7 mm max on the brackets, against 0.4 mm
    for a 16,384-point covariance).
    """
    km = config.cloud_k_moment
    if f is not None and km > 0:
        j = f["idx"][:, min(km, f["idx"].shape[1] - 1)]
        xw = _sg(x, config)
        wts = ((xw[j] - xw) ** 2).sum(-1)
        wts = wts / wts.sum().clamp_min(1e-300)
    else:
        wts = torch.full((x.shape[0],), 1.0 / x.shape[0], dtype=x.dtype, device=x.device)
    c = (wts[:, None] * x).sum(dim=0)
    d = x - c
    cov = (d * wts[:, None]).T @ d
    dn = d.detach().cpu().numpy()
    if config.cloud_straight_through:
        w, v = np.linalg.eigh(cov.detach().cpu().numpy())
        order = np.argsort(w)[::-1]
        w = w[order]
        ax = _sign_fix(v[:, order].T)
        ax = resolve_degenerate_axes(w, ax, dn, config.degenerate_axis_tol)
        axes = torch.as_tensor(ax, dtype=x.dtype, device=x.device)
    else:
        wt, v = torch.linalg.eigh(cov)
        axes = torch.flip(v, [1]).T
        w, ax = wt.detach().cpu().numpy()[::-1].copy(), axes.detach().cpu().numpy()
    extra = mirror_plane_normals(w, ax, dn, config.symmetry_axis_tol)[3:]
    cands = torch.cat([axes, torch.as_tensor(extra, dtype=x.dtype, device=x.device).reshape(-1, 3)])
    return c, axes, d @ axes.T, cands


# ---------------------------------------------------------------------------
# the measurement
# ---------------------------------------------------------------------------


def _volume(
    x: torch.Tensor, f: dict[str, Any], tau_eff: torch.Tensor, normals: torch.Tensor | None, config: MeasureConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Volume mm^3 and surface area mm^2 of the cloud.

    Points only: V = sum_i a_i tau_i, a_i the mid-surface area per point from
    the footprint of its neighbourhood (thin-wall formula). With outward normals:
    divergence theorem V = 1/3 sum_i A_i (x_i - c) . n_i, A_i the point's skin
    area from the footprint of its same-side neighbours (n_j . n_i > 0.5).
    """
    if normals is None:
        a = f["area"]
        return (a * tau_eff).sum(), 2.0 * a.sum()
    nrm = normals / normals.norm(dim=1, keepdim=True).clamp_min(1e-12)
    idx = f["idx"][:, : min(config.cloud_k_fit, f["idx"].shape[1])]
    nd = nrm.detach()
    same = ((nd[idx] * nd[:, None, :]).sum(-1) > 0.5).to(x.dtype)  # same side of the wall
    cnt = same.sum(dim=1).clamp_min(1.0)
    nb = x[idx]
    mu = (nb * same[..., None]).sum(1, keepdim=True) / cnt[:, None, None]
    dd = (nb - mu) * same[..., None]
    cov = dd.transpose(1, 2) @ dd / cnt[:, None, None]
    t1, t2 = _tangent_basis(nd)
    c11 = torch.einsum("nd,nde,ne->n", t1, cov, t1)
    c22 = torch.einsum("nd,nde,ne->n", t2, cov, t2)
    c12 = torch.einsum("nd,nde,ne->n", t1, cov, t2)
    footprint = 4.0 * math.pi * torch.sqrt((c11 * c22 - c12**2).clamp_min(0.0) + 1e-12)
    # E[footprint] / k of k uniform samples ~ 0.95 - 1.5 / k (simulated, k = 16..32)
    area = footprint / ((0.95 - 1.5 / cnt) * cnt)
    c = x.mean(dim=0)
    vol = (area * ((x - c) * nrm).sum(-1)).sum() / 3.0
    return vol, area.sum()


def _check_which(which: Any) -> frozenset[str]:
    """``which`` (None or parameter names) as a set of PARAMETER_NAMES; PointCloudError naming the
    unknown ones."""
    if which is None:
        return frozenset(PARAMETER_NAMES)
    names = frozenset([which] if isinstance(which, str) else which)
    bad = sorted(names - set(PARAMETER_NAMES))
    if bad or not names:
        raise PointCloudError(f"which: need one or more of {', '.join(PARAMETER_NAMES)}, got {sorted(names)}")
    return names


def _measure_one(
    x: torch.Tensor, config: MeasureConfig, normals: torch.Tensor | None,
    plane: tuple[torch.Tensor, float, torch.Tensor] | None = None, track_iters: int = 3,
    which: frozenset[str] = frozenset(PARAMETER_NAMES),
) -> tuple[torch.Tensor, dict[str, Any]]:
    """g of one cloud (6,) and its by-products; ``plane`` (normal (3,), offset from the centroid,
    mm, normal in the principal frame (3,); an earlier call's ``extra["best_plane"]``): score
    that mirror plane only (``_tracked_symmetry``) instead of the candidate search. Only the
    parameters in ``which`` are computed, the others are NaN: length alone needs no surface fits,
    and symmetry (the mirror search) is skipped unless asked for."""
    nan = x.new_tensor(float("nan"))
    f = cloud_neighbours(x, config) if which <= {"length"} else cloud_fields(x, config)
    c, axes, proj, cands = _principal(x, config, f)
    extents = proj.max(dim=0).values - proj.min(dim=0).values
    extra: dict[str, Any] = {"extents": extents, "centroid": c, "axes": axes, "area": nan, "best_plane": None}
    curv = thickness = local = vol = sym = nan
    if not which <= {"length"}:
        keep = f["keep"]
        n = x.shape[0]
        tau_c, conf = _crease_corrected(f, config)
        # thickness field smoothed over the nearest fits on the point's own wall,
        # weighted by their confidence (the fit noise, ~1-3 %, would otherwise widen
        # the distribution and bias the 90th percentile up)
        ks = min(config.cloud_k_smooth, f["fit_idx"].shape[1])
        nb_idx = f["fit_idx"][:, :ks]
        wk = conf[nb_idx] * f["fit_w"][:, :ks]
        tau_s = (tau_c[nb_idx] * wk).sum(1) / wk.sum(1).clamp_min(1e-12)
        band = config.cloud_quantile_band
        thickness = _band_mean(tau_s, config.thickness_percentile, band, conf)
        local = _band_mean(tau_s, config.local_thickness_percentile, band, conf)
        if int(keep.sum()) < max(16, n // 20):  # almost everything is a crease: use every fit
            keep = torch.ones_like(keep)
        curv = f["kappa"][keep].mean()
        if "volume" in which:
            # every point carries the smoothed, crease-corrected wall thickness of its
            # neighbourhood into the volume (a point's own crease fit has a heavy tail:
            # the hub caps' volume read +50 % with it), capped at cloud_crease_cap x the
            # local thickness
            tau_eff = torch.minimum(tau_s, config.cloud_crease_cap * _sg(local, config))
            vol, extra["area"] = _volume(x, f, tau_eff, normals, config)
    if "symmetry" in which:
        if plane is None:
            scores, planes, offsets = _symmetry(x, c, cands, f, config)
        else:
            scores, planes, offsets = _tracked_symmetry(x, c, axes, plane, f, config, track_iters)
        best = int(torch.argmax(scores.detach()))
        sym = scores.max()
        extra.update(scores=scores, planes=planes, best_plane=(
            planes[best].detach().clone(), float(offsets[best].detach() - c.detach() @ planes[best].detach()),
            axes.detach() @ planes[best].detach()))
    vals = dict(zip(PARAMETER_NAMES, (extents[0], curv, thickness, sym, vol / 1000.0, local)))
    out = torch.stack([vals[name] if name in which else nan for name in PARAMETER_NAMES])
    return out, extra


def measure_cloud(
    points: torch.Tensor, config: MeasureConfig = DEFAULT_MEASURE_CONFIG, normals: torch.Tensor | None = None,
    which: Sequence[str] | None = None,
) -> torch.Tensor:
    """g(X): the six parameters of a point cloud, differentiable w.r.t. ``points``.

    points : (N, 3) or (B, N, 3) float tensor, mm, roughly uniform samples of
        the part's whole surface (both skins of every wall), N >= config.cloud_min_points.
    config : MeasureConfig (the ``cloud_*`` fields and the shared definitions).
    normals : optional tensor shaped like ``points``, outward unit normals; used
        for the volume only (divergence theorem). The points-only path is the
        main one.
    which : the parameters to compute (PARAMETER_NAMES; None: all six); the others are NaN.
        The computed ones are the same values and gradients as with all six; length alone
        skips the surface fits, and without symmetry the mirror search is skipped (what a
        consistency loss over the given parameters needs).
    Returns (6,) or (B, 6) in PARAMETER_NAMES order -- length mm, curvature
    mm^-1, thickness mm, symmetry (0..1), volume cm^3, local_thickness mm --
    with the dtype of ``points`` (computed in float64).
    Raises PointCloudError for a wrong shape or dtype, non-finite values, too
    few points, or ``normals`` of another shape.
    Cost at N = 2,048: ~75 ms forward, ~130 ms with backward, one torch thread
    (more intra-op threads were much slower on a busy 2-core machine; the
    thread count is the caller's setting).
    """
    pts = _check_cloud(points, config)
    names = _check_which(which)
    batched = pts.ndim == 3
    xb = pts if batched else pts[None]
    nb = None
    if normals is not None:
        if not isinstance(normals, torch.Tensor) or tuple(normals.shape) != tuple(pts.shape):
            raise PointCloudError(
                f"normals must be a tensor of the same shape as points {tuple(pts.shape)}, "
                f"got {tuple(getattr(normals, 'shape', ()))}"
            )
        if not bool(torch.isfinite(normals).all()):
            raise PointCloudError("normals contain NaN or infinite values")
        nb = normals if batched else normals[None]
    outs = []
    for b in range(xb.shape[0]):
        x = xb[b].to(torch.float64)
        nrm = None if nb is None else nb[b].to(torch.float64)
        out, _ = _measure_one(x, config, nrm, which=names)
        outs.append(out)
    res = torch.stack(outs).to(pts.dtype)
    return res if batched else res[0]


class TrackedMeasure:
    """g(.) over a sequence of nearby clouds -- the x0_hat of successive reverse steps of one
    sampling run -- with the mirror plane tracked from call to call (ours).

    Every ``refresh``-th call (the first included) is ``measure_cloud`` unchanged: the full
    search over the candidate planes. The calls in between score only the best plane of the
    previous call, moved to the new centroid and refined by ``track_iters`` Gauss-Newton steps
    (``cloud_symmetry._tracked_symmetry``): the mirror search is ~45 % of ``measure_cloud``'s
    cost at 2,048 points. Under ``cloud_straight_through`` the plane carries no gradient
    either way, so a call returns the same values and gradient as ``measure_cloud`` whenever the
    tracked plane is the one the search would pick. Length, curvature, thickness, volume and
    local thickness are always computed in full.

    refresh : full search every this many calls (1: always, i.e. ``measure_cloud``).
    track_iters : Gauss-Newton steps of the tracked plane (>= 1).
    which : the parameters to compute, as ``measure_cloud``'s (None: all six).
    A batch of another size than the last call's starts over with a full search.
    """

    def __init__(self, config: MeasureConfig = DEFAULT_MEASURE_CONFIG, refresh: int = 10,
                 track_iters: int = 3, which: Sequence[str] | None = None) -> None:
        for name, v in (("refresh", refresh), ("track_iters", track_iters)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise PointCloudError(f"TrackedMeasure: {name} must be an int >= 1, got {v!r}")
        self.config = config
        self.which = _check_which(which)
        self.refresh = refresh
        self.track_iters = track_iters
        self.calls = 0
        self._planes: list[tuple[torch.Tensor, float, torch.Tensor]] | None = None

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) or (N, 3) mm -> (B, 6) or (6,), as ``measure_cloud``."""
        pts = _check_cloud(points, self.config)
        batched = pts.ndim == 3
        xb = pts if batched else pts[None]
        full = self.calls % self.refresh == 0 or self._planes is None or len(self._planes) != xb.shape[0]
        outs, planes = [], []
        for b in range(xb.shape[0]):
            plane = None if full else self._planes[b]  # type: ignore[index]
            out, extra = _measure_one(xb[b].to(torch.float64), self.config, None, plane, self.track_iters,
                                      self.which)
            outs.append(out)
            planes.append(extra["best_plane"])
        self._planes = planes if "symmetry" in self.which else None
        self.calls += 1
        res = torch.stack(outs).to(pts.dtype)
        return res if batched else res[0]


def measure_points(
    points: np.ndarray, config: MeasureConfig = DEFAULT_MEASURE_CONFIG, normals: np.ndarray | None = None
) -> Measurement:
    """Numpy wrapper of :func:`measure_cloud` for one cloud (N, 3), mm.

    Returns a :class:`Measurement`; ``area`` is the cloud's surface-area
    estimate (points only: 2 x the mid-surface area) and ``symmetry_normal`` the
    normal of the best refined mirror plane.
    """
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[-1] != 3:
        raise PointCloudError(f"points must have shape (N, 3), got {p.shape}")
    if not np.issubdtype(p.dtype, np.number):
        raise PointCloudError(f"points must be numeric, got dtype {p.dtype}")
    x = _check_cloud(torch.as_tensor(p, dtype=torch.float64), config)
    nt = None
    if normals is not None:
        nn = np.asarray(normals, dtype=np.float64)
        if nn.shape != p.shape:
            raise PointCloudError(f"normals must have shape {p.shape}, got {nn.shape}")
        if not np.all(np.isfinite(nn)):
            raise PointCloudError("normals contain NaN or infinite values")
        nt = torch.as_tensor(nn)
    with torch.no_grad():
        out, extra = _measure_one(x, config, nt)
    vals = out.numpy()
    best = int(torch.argmax(extra["scores"]))
    return Measurement(
        length=vals[0],
        curvature=vals[1],
        thickness=vals[2],
        symmetry=vals[3],
        volume=vals[4],
        local_thickness=vals[5],
        area=float(extra["area"]),
        extents=extra["extents"].numpy(),
        centroid=extra["centroid"].numpy(),
        axes=extra["axes"].numpy(),
        symmetry_normal=extra["planes"][best].numpy(),
    )
