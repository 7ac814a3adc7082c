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
crease or a plate edge: it is dropped from the curvature and thickness
statistics.

Definitions and measured accuracy: docs/parameters.md. All lengths mm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from paramcad.errors import PointCloudError
from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig, Measurement
from paramcad.measure.mesh import mirror_plane_normals, resolve_degenerate_axes

__all__ = ["measure_cloud", "measure_points", "cloud_fields"]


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


def _band_mean(
    values: torch.Tensor, q: float, half_width: float, weights: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean of the values whose (weighted) rank lies in [q - hw, q + hw] percent.

    values : (N,); weights : (N,) >= 0 (not all 0) or None (equal).
    Equals the q-th percentile where the field is flat around it, and spreads
    the gradient over 2 hw percent of the points instead of one or two.
    """
    if weights is None:
        s, _ = torch.sort(values)
        n = s.shape[0]
        lo = int(math.floor(max(q - half_width, 0.0) / 100.0 * (n - 1)))
        hi = int(math.ceil(min(q + half_width, 100.0) / 100.0 * (n - 1)))
        return s[lo : hi + 1].mean()
    # The weighted quantile function Q(p) integrated over the band: every value
    # covers the rank interval [start, end) of its weight and counts with its
    # overlap with the band. Continuous in the values (two values that swap
    # ranks are equal at the swap) and in the weights, unlike a hard selection.
    s, order = torch.sort(values)
    w = weights[order]
    cw = torch.cumsum(w, 0)
    tot = cw[-1].clamp_min(1e-300)
    end = 100.0 * cw / tot
    start = 100.0 * (cw - w) / tot
    lo, hi = max(q - half_width, 0.0), min(q + half_width, 100.0)
    overlap = (torch.clamp(end, max=hi) - torch.clamp(start, min=lo)).clamp_min(0.0)
    return (s * overlap).sum() / overlap.sum().clamp_min(1e-300)


def _crease_corrected(f: dict[str, Any], config: MeasureConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Wall thickness (N,) mm of every fit, corrected for its crease residual, and its
    confidence (N,) in [0, 1] (no gradient).

    A fit across a crease, a flange or a plate edge (relative RMS residual
    rr = rms / scale above ``cloud_crease_residual`` r0) overestimates the wall:
    measured against the rolling-ball field of the dataset's parts, log(tau_fit
    / tau) grows by ~ ``cloud_crease_bias`` (2) x (rr - r0) for rr up to ~0.25,
    with a scatter of ~0.15-0.2. The corrected value is tau exp(-2 (rr - r0)+),
    its weight in the thickness quantiles exp(-((rr - r0)+ / ``cloud_crease_weight``)^2):
    clean fits count fully, crease fits a little -- they decide only where clean
    fits are rare (small ribbed parts, flanges below the cloud's resolution).
    Both carry the gradient of rr only without ``cloud_straight_through``.
    """
    rr = _sg(f["rms"] / f["sheet"][4], config)
    ex = (rr - config.cloud_crease_residual).clamp_min(0.0)
    tau_c = f["tau"] * torch.exp(-config.cloud_crease_bias * ex)
    if config.cloud_crease_weight > 0:
        conf = torch.exp(-((ex / config.cloud_crease_weight) ** 2))
    else:
        conf = (ex <= 0).to(rr.dtype)
    return tau_c, conf.clamp_min(1e-9)  # every fit keeps a trace of weight (no 0 / 0)


def _sign_fix(ax: np.ndarray) -> np.ndarray:
    ax = ax.copy()
    for i in range(2):
        j = int(np.argmax(np.abs(ax[i])))
        if ax[i, j] < 0:
            ax[i] = -ax[i]
    ax[2] = np.cross(ax[0], ax[1])
    return ax


def _sg(t: torch.Tensor, config: MeasureConfig) -> torch.Tensor:
    """Stop-gradient under ``config.cloud_straight_through``."""
    return t.detach() if config.cloud_straight_through else t


def _tangent_basis(e3: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit tangents (N, 3) x 2 orthogonal to the unit normals e3 (N, 3).

    Built from the coordinate axis least aligned with e3 (a piecewise-smooth
    choice), not from the two larger eigenvectors, whose gradient blows up
    where their eigenvalues are equal (a disk-like neighbourhood).
    """
    eye = torch.eye(3, dtype=e3.dtype, device=e3.device)
    a = eye[torch.argmin(e3.detach().abs(), dim=1)]
    t1 = a - (a * e3).sum(-1, keepdim=True) * e3
    t1 = t1 / t1.norm(dim=-1, keepdim=True)
    return t1, torch.linalg.cross(e3, t1)


def _fit_neighbourhoods(xn: np.ndarray, near: np.ndarray, config: MeasureConfig) -> tuple[np.ndarray, np.ndarray]:
    """Neighbourhoods of the two-sheet fit: (N, k) indices and (N, k) 0/1 weights.

    xn : (N, 3) float, mm; near : (N, k) nearest-neighbour indices (column 0 =
    the point). A neighbour belongs to the point's wall if its offset along the
    point's normal (PCA of the k nearest) is at most ``cloud_gate_wall`` +
    ``cloud_gate_slope`` x its lateral distance. The parallel wall across a
    shallow cavity (a closed housing 17-23 mm high sampled at ~10 mm spacing: a
    k = 32 neighbourhood reaches the far wall, and the fit paired the wrong
    skins, 10-14 mm for a 2 mm wall) then gets weight 0; the point's own two
    skins do not (offset <= wall), nor a curved skin, which bends away by
    ~ kappa lat^2 / 2 <= slope x lat where the neighbourhood is smaller than
    the radius of curvature. The rejected neighbours lie beyond the accepted
    ones across the cavity, so the accepted ones still cover a disk of the
    wall (the footprint area stays unbiased). No gradient (a discrete choice).
    """
    n, k = near.shape
    if config.cloud_gate_wall <= 0:
        return near, np.ones((n, k))
    rel = xn[near] - xn[:, None, :]  # (N, k, 3)
    dd = rel - rel.mean(axis=1, keepdims=True)
    _, vec = np.linalg.eigh(np.matmul(dd.transpose(0, 2, 1), dd))
    n0 = vec[..., 0]  # (N, 3) unsigned normal
    zz = np.abs(np.matmul(rel, n0[:, :, None])[..., 0])
    lat = np.sqrt(np.maximum((rel * rel).sum(-1) - zz * zz, 0.0))
    ok = zz <= config.cloud_gate_wall + config.cloud_gate_slope * lat
    ok[:, 0] = True
    return near, ok.astype(np.float64)


def _sheet_pass(
    a6: torch.Tensor,
    a6w: torch.Tensor,
    us: torch.Tensor,
    vs: torch.Tensor,
    z: torch.Tensor,
    w: torch.Tensor,
    mid: torch.Tensor,
    eye10: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """One relabel-and-refit pass of the two-sheet quadric (weighted least squares).

    a6 (N, k, 6) quadric design in scaled in-plane coordinates us, vs (N, k);
    a6w = a6 x weights w (N, k); z (N, k) offsets along the normal, mm; mid
    (N, k) offsets from the previous mid-surface (their signs are the skin
    labels). Returns the solution (N, 10) = (beta (6), h, eta (3)), the new
    offsets from the mid-surface (N, k), the labels (N, k) and the design (N, k, 10).
    """
    lab = torch.sign(mid.detach())
    lab = torch.where(lab == 0, torch.ones_like(lab), lab)
    sk = lab[..., None] * torch.stack([torch.ones_like(us), us * us, us * vs, vs * vs], dim=-1)
    a10w = torch.cat([a6w, sk * w[..., None]], dim=-1)  # (N, k, 10), rows of weight 0 are 0
    zw = z * w
    # w is 0/1, so A^T W A = (W A)^T (W A)
    sol = torch.linalg.solve(a10w.transpose(1, 2) @ a10w + 1e-9 * eye10, (a10w.transpose(1, 2) @ zw[..., None])[..., 0])
    mid = z - (a6 @ sol[:, :6, None])[..., 0]
    return sol, mid, lab, a10w


def _area_factor(count: torch.Tensor, config: MeasureConfig) -> torch.Tensor:
    """E[footprint 4 pi sqrt(det C2)] / k of k uniform samples, k = ``count`` (N,).

    ``config.cloud_area_factor`` at k = cloud_k_fit; fewer neighbours cover
    relatively less (simulated: 0.86 at 16, 0.91 at 24, 0.92 at 32), modelled
    as c(k) = c_K - 0.06 (16 / k - 16 / K) / (1 - 16 / K) ... clipped at k >= 8.
    """
    kk = count.clamp_min(8.0)
    big = float(config.cloud_k_fit)
    return config.cloud_area_factor - 0.06 * (16.0 / kk - 16.0 / big) / max(1.0 - 16.0 / big, 1e-6)


# ---------------------------------------------------------------------------
# per-point fields
# ---------------------------------------------------------------------------


def cloud_fields(x: torch.Tensor, config: MeasureConfig = DEFAULT_MEASURE_CONFIG) -> dict[str, Any]:
    """Per-point fields of one cloud ``x`` (N, 3), mm (float64 recommended).

    Returns a dict: ``tau`` (N,) wall thickness mm (2 |h|); ``kappa`` (N,)
    min(|k_max|, clip) of the mid-surface at the point, mm^-1; ``rms`` (N,) RMS
    residual of the two-sheet fit, mm; ``keep`` (N,) bool, not a crease fit;
    ``area`` (N,) mid-surface area per point, mm^2; ``spacing`` (N,) mm;
    ``normal`` (N, 3) local PCA normal; ``idx`` (N, K) neighbour indices
    (row 0 = the point); ``sheet`` a tuple (mu, e1, e2, e3, scale, beta, h, eta,
    label, own residual) describing every point's fit (detached under
    ``cloud_straight_through``).
    """
    from scipy.spatial import cKDTree

    cfg = config
    n = x.shape[0]
    k = min(cfg.cloud_k_fit, n)
    kd = min(cfg.cloud_k_density + 1, n)
    kmax = max(k, kd)
    xn = x.detach().cpu().numpy()
    tree = cKDTree(xn)
    _, idx_np = tree.query(xn, k=kmax)
    idx_np = np.asarray(idx_np, dtype=np.int64).reshape(n, kmax)
    # make row 0 the point itself (duplicates may come first otherwise)
    idx_np[:, 0] = np.arange(n)
    idx_fit, wfit = _fit_neighbourhoods(xn, idx_np[:, :k], cfg)
    idx = torch.from_numpy(idx_np).to(x.device)
    dt, dev = x.dtype, x.device

    fidx = torch.from_numpy(idx_fit).to(dev)
    w = torch.from_numpy(wfit).to(dev, dt)  # (N, k) 0/1 neighbour weights
    wsum = w.sum(dim=1)
    nb = x[fidx]  # (N, k, 3)
    mu = (nb * w[..., None]).sum(dim=1, keepdim=True) / wsum[:, None, None]
    dd = nb - mu
    ddw = dd * w[..., None]
    cov = ddw.transpose(1, 2) @ dd / wsum[:, None, None]
    if cfg.cloud_straight_through:  # numpy's batched 3x3 eigh is ~10x faster than torch's on CPU
        wn, vn = np.linalg.eigh(cov.detach().cpu().numpy())
        wc = torch.from_numpy(wn).to(dev, dt)
        e3 = torch.from_numpy(np.ascontiguousarray(vn[..., 0])).to(dev, dt)
    else:
        wc, vc = torch.linalg.eigh(cov)
        e3 = vc[..., 0]
    e1, e2 = _tangent_basis(e3)
    u = torch.einsum("nkd,nd->nk", dd, e1)
    vv = torch.einsum("nkd,nd->nk", dd, e2)
    z = torch.einsum("nkd,nd->nk", dd, e3)
    scale = _sg(torch.sqrt(wc[:, 2].clamp_min(1e-12)), cfg)[:, None]  # ~ neighbourhood radius / 2
    # (the fit is invariant to this scale and to the in-plane rotation of e1, e2)
    us, vs = u / scale, vv / scale
    ones = torch.ones_like(us)
    a6 = torch.stack([us * us, us * vs, vs * vs, us, vs, ones], dim=-1)  # (N, k, 6)
    eye6 = torch.eye(6, dtype=dt, device=dev)
    a6w = a6 * w[..., None]
    with torch.no_grad():
        b0 = torch.linalg.solve(a6w.transpose(1, 2) @ a6 + 1e-9 * eye6, (a6w.transpose(1, 2) @ z[..., None])[..., 0])
        mid = z - (a6 @ b0[..., None])[..., 0]
    eye10 = torch.eye(10, dtype=dt, device=dev)
    for it in range(cfg.cloud_sheet_iters):
        last = it == cfg.cloud_sheet_iters - 1  # earlier passes only relabel: no graph
        with torch.set_grad_enabled(torch.is_grad_enabled() and last):
            sol, mid, lab, a10w = _sheet_pass(a6, a6w, us, vs, z, w, mid, eye10)
    beta, h, eta = sol[:, :6], sol[:, 6], sol[:, 7:]
    resid = z * w - (a10w @ sol[..., None])[..., 0]  # 0 where w = 0 (row 0, the point, has w = 1)
    rms = torch.sqrt((w * resid**2).sum(dim=1) / wsum + 1e-12)
    tau = 2.0 * torch.sqrt(h**2 + 1e-12)

    # curvature of the mid-surface Q at the point's own (u, v)
    s = scale[:, 0]
    up, vp = us[:, 0], vs[:, 0]
    fxx = 2 * beta[:, 0] / s**2
    fxy = beta[:, 1] / s**2
    fyy = 2 * beta[:, 2] / s**2
    gx = (2 * beta[:, 0] * up + beta[:, 1] * vp + beta[:, 3]) / s
    gy = (beta[:, 1] * up + 2 * beta[:, 2] * vp + beta[:, 4]) / s
    ww = 1 + gx**2 + gy**2
    hm = ((1 + gy**2) * fxx - 2 * gx * gy * fxy + (1 + gx**2) * fyy) / (2 * ww**1.5)
    kg = (fxx * fyy - fxy**2) / ww**2
    kmax_abs = hm.abs() + torch.sqrt((hm**2 - kg).clamp_min(0.0) + 1e-10)
    kappa = kmax_abs.clamp(max=cfg.curvature_clip)

    # crease fits: residual large against the neighbourhood scale
    keep = (rms / s).detach() <= cfg.cloud_crease_residual

    # per-point mid-surface area: the k neighbours cover the footprint
    # 4 pi sqrt(det C2) (C2 = in-plane covariance; exact for a uniform disk and
    # within ~6 % for a half disk at a plate edge), so a point stands for
    # footprint / (c k) of mid-surface, c = E[footprint] / k for uniform samples
    c11 = torch.einsum("nd,nde,ne->n", e1, cov, e1)
    c22 = torch.einsum("nd,nde,ne->n", e2, cov, e2)
    c12 = torch.einsum("nd,nde,ne->n", e1, cov, e2)
    det2 = (c11 * c22 - c12**2).clamp_min(0.0)
    # A point between the skins of a wall (plate edge, hole wall) is no
    # mid-surface area: the skins already cover it. Such a point lies at the rim
    # of its neighbourhood (b = |(u_p, v_p)| / scale ~ 0.7, against ~ 0.2 on a
    # skin or across a crease) and off the skins (|offset from Q| / h < 1): its
    # area is scaled by (|offset| / h)^p, gated in between b0 and b1.
    side = _sg((mid[:, 0].abs() / h.abs().clamp_min(1e-9)).clamp(0.0, 1.0), cfg)
    bnd = _sg(torch.sqrt(up**2 + vp**2 + 1e-12), cfg)
    b0, b1 = cfg.cloud_edge_gate
    gate = ((bnd - b0) / (b1 - b0)).clamp(0.0, 1.0)
    area = 4.0 * math.pi * torch.sqrt(det2 + 1e-12) / (_area_factor(wsum, cfg) * wsum)
    area = area * (1.0 - gate * (1.0 - side**cfg.cloud_edge_power))
    rho = torch.linalg.norm(x[idx[:, kd - 1]] - x, dim=1)
    kk = kd - 1
    spacing = _sg(torch.sqrt(math.pi * rho**2 / kk), cfg)
    return {
        "x": x,
        "tau": tau,
        "kappa": kappa,
        "rms": rms,
        "keep": keep,
        "rho": rho,
        "area": area,
        "side": side,
        "bnd": bnd,
        "kd": kk,
        "spacing": spacing,
        "normal": _sg(e3, cfg),
        "idx": idx,
        "fit_idx": fidx,
        "fit_w": w,
        "tree": tree,
        "sheet": tuple(
            _sg(t, cfg)
            for t in (mu[:, 0], e1, e2, e3, s, beta, h, eta, lab[:, 0], resid[:, 0])
        ),
    }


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
# symmetry
# ---------------------------------------------------------------------------


def _mirror_dist2(
    x: torch.Tensor,
    nrm: torch.Tensor,
    off: torch.Tensor,
    f: dict[str, Any],
    config: MeasureConfig,
    k: int | None = None,
    skin: bool = True,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Squared distance (M,) from the mirrored points of ``x`` (M, 3) to the cloud.

    Plane {y : nrm . y = off}. For the ``k`` (default ``cloud_k_symmetry``)
    neighbours q_j of a mirrored point x', the distance to the skin through q_j
    is measured along q_j's normal, to its tangent plane and (``skin``) to its
    fitted skin quadric -- the smaller counts -- plus the lateral excess beyond
    ``cloud_lateral_cutoff`` x q_j's spacing; the minimum over j is returned,
    with the mirrored points (M, 3) and the chosen neighbour (M,).
    """
    k = min(k or config.cloud_k_symmetry, f["idx"].shape[0])
    sd = x @ nrm - off
    xm = x - 2.0 * sd[:, None] * nrm[None, :]
    _, idx = f["tree"].query(xm.detach().cpu().numpy(), k=k)
    idx = torch.from_numpy(np.asarray(idx, dtype=np.int64).reshape(-1, k)).to(x.device)
    xall = f["x"]
    q = xall[idx]  # (M, k, 3)
    dv = xm[:, None, :] - q
    e3 = f["sheet"][3][idx]
    nz = torch.einsum("nkd,nkd->nk", dv, e3)
    lat2 = (dv**2).sum(-1) - nz**2
    lat = torch.sqrt(lat2.clamp_min(0.0) + 1e-12)
    excess = torch.relu(lat - config.cloud_lateral_cutoff * f["spacing"][idx])
    if skin:
        mu, e1, e2, _, s, beta, h, eta, lab, res0 = (t[idx] for t in f["sheet"])
        r = xm[:, None, :] - mu
        uu = torch.einsum("nkd,nkd->nk", r, e1) / s
        vv = torch.einsum("nkd,nkd->nk", r, e2) / s
        ww = torch.einsum("nkd,nkd->nk", r, e3)
        quad = torch.stack([uu * uu, uu * vv, vv * vv], -1)
        qv = (quad * beta[..., :3]).sum(-1) + beta[..., 3] * uu + beta[..., 4] * vv + beta[..., 5]
        zq = ww - qv - lab * (h + (quad * eta).sum(-1)) - res0
        d2 = torch.minimum(nz**2, zq**2) + excess**2
    else:
        d2 = nz**2 + excess**2
    best = d2.argmin(dim=1)
    dmin = d2.gather(1, best[:, None])[:, 0]
    return dmin, xm, idx.gather(1, best[:, None])[:, 0]


def _refine_plane(
    x: torch.Tensor, nrm: torch.Tensor, off: torch.Tensor, f: dict[str, Any], config: MeasureConfig
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Gauss-Newton refinement of a mirror plane, see docs/parameters.md.

    Minimises sum_i w_i (m_j . (R(x_i) - q_j))^2 over the plane, m_j the normal of
    the matched neighbour, with robust weights exp(-d^2 / b^2) and a bandwidth
    b shrinking from 4 h to h. Returns the plane's normal (3,), offset () and its
    point-to-plane mirror score on the subsample at the last step (a float).
    """
    st = config.cloud_straight_through
    xall = x.detach() if st else x
    # subsample: every stride-th point by distance from the centroid (invariant
    # to the order of the input and to rigid motions, unlike a plain slice)
    stride = max(1, xall.shape[0] // config.cloud_refine_points)
    order = torch.argsort((xall.detach() - xall.detach().mean(0)).norm(dim=1))
    xd = xall[order[::stride]]
    e3 = f["sheet"][3]
    n_, d_ = (nrm.detach().clone(), off.detach().clone()) if st else (nrm, off)
    h = config.symmetry_bandwidth
    iters = config.symmetry_refine_iters
    ex, ey = torch.tensor([1.0, 0.0, 0.0], dtype=x.dtype), torch.tensor([0.0, 1.0, 0.0], dtype=x.dtype)
    with torch.set_grad_enabled(not st and torch.is_grad_enabled()):
        for it in range(iters):
            b = h * (4.0 ** (1.0 - it / max(iters - 1, 1)))
            d2, xm, j = _mirror_dist2(xd, n_, d_, f, config, k=4, skin=False)
            m = e3[j]
            r = torch.einsum("nd,nd->n", m, xm - xall[j])
            w = torch.exp(-d2 / b**2)
            t1 = torch.linalg.cross(n_, ex if float(n_[0].detach().abs()) < 0.9 else ey)
            t1 = t1 / t1.norm()
            t2 = torch.linalg.cross(n_, t1)
            sx = xd @ n_ - d_
            mn = m @ n_
            ja = -2.0 * ((xd @ t1) * mn + sx * (m @ t1))
            jb = -2.0 * ((xd @ t2) * mn + sx * (m @ t2))
            je = 2.0 * mn
            jac = torch.stack([ja, jb, je], dim=1)
            ata = (jac * w[:, None]).T @ jac + 1e-9 * torch.eye(3, dtype=x.dtype)
            atb = (jac * w[:, None]).T @ r
            step = -torch.linalg.solve(ata, atb)
            rot = step[:2].clamp(-0.1, 0.1)  # at most ~6 deg per step
            n_new = n_ + rot[0] * t1 + rot[1] * t2
            n_ = n_new / n_new.norm()
            d_ = d_ + step[2]
        sub_score = float(torch.exp(-d2.detach() / h**2).mean()) if iters else 0.0
    return n_, d_, sub_score


def _symmetry(
    x: torch.Tensor, c: torch.Tensor, cands: torch.Tensor, f: dict[str, Any], config: MeasureConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mirror scores (M,) of the refined candidate planes through the centroid
    (normals ``cands`` (M, 3), see ``mirror_plane_normals``) and their normals (M, 3).

    A plane whose unrefined score (on the refinement subsample) is more than
    ``symmetry_prune`` below the best one cannot become the maximum: it keeps
    that unrefined score and is neither refined nor rescored (saves ~40 %);
    likewise a refined plane ``symmetry_prune_refined`` below the best refined one.
    """
    h = config.symmetry_bandwidth
    st = config.cloud_straight_through
    m = cands.shape[0]
    n0s = [_sg(cands[i], config) for i in range(m)]
    d0s = [(c @ n) if not st else (c @ n).detach() for n in n0s]
    stride = max(1, x.shape[0] // config.cloud_refine_points)
    sub = x.detach()[::stride]
    with torch.no_grad():
        rough = torch.stack(
            [torch.exp(-_mirror_dist2(sub, n.detach(), d.detach(), f, config, k=4, skin=False)[0] / h**2).mean()
             for n, d in zip(n0s, d0s)]
        )
    scores: list[torch.Tensor | None] = [None] * m
    normals: list[torch.Tensor] = list(n0s)
    refined: dict[int, tuple[torch.Tensor, torch.Tensor, float]] = {}
    for i in range(m):
        if config.symmetry_refine_iters and float(rough[i]) < float(rough.max()) - config.symmetry_prune:
            scores[i] = rough[i].to(x.dtype)
            continue
        if config.symmetry_refine_iters:
            refined[i] = _refine_plane(x, n0s[i], d0s[i], f, config)
        else:
            refined[i] = (n0s[i], d0s[i], 1.0)
    best_sub = max(r[2] for r in refined.values())
    for i, (n_, d_, sub_score) in refined.items():
        normals[i] = n_
        if sub_score < best_sub - config.symmetry_prune_refined:  # cannot win: not rescored
            scores[i] = torch.tensor(sub_score, dtype=x.dtype)
            continue
        d2, _, _ = _mirror_dist2(x, n_, d_, f, config)
        scores[i] = torch.exp(-d2 / h**2).mean()
    return torch.stack([sc for sc in scores if sc is not None]), torch.stack(normals)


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


def _measure_one(
    x: torch.Tensor, config: MeasureConfig, normals: torch.Tensor | None
) -> tuple[torch.Tensor, dict[str, Any]]:
    f = cloud_fields(x, config)
    c, axes, proj, cands = _principal(x, config, f)
    extents = proj.max(dim=0).values - proj.min(dim=0).values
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
    # every point carries the smoothed, crease-corrected wall thickness of its
    # neighbourhood into the volume (a point's own crease fit has a heavy tail:
    # the hub caps' volume read +50 % with it), capped at cloud_crease_cap x the
    # local thickness
    tau_eff = torch.minimum(tau_s, config.cloud_crease_cap * _sg(local, config))
    vol, area = _volume(x, f, tau_eff, normals, config)
    scores, planes = _symmetry(x, c, cands, f, config)
    sym = scores.max()
    out = torch.stack([extents[0], curv, thickness, sym, vol / 1000.0, local])
    extra = {"extents": extents, "centroid": c, "axes": axes, "scores": scores, "planes": planes, "area": area}
    return out, extra


def measure_cloud(
    points: torch.Tensor, config: MeasureConfig = DEFAULT_MEASURE_CONFIG, normals: torch.Tensor | None = None
) -> torch.Tensor:
    """g(X): the six parameters of a point cloud, differentiable w.r.t. ``points``.

    points : (N, 3) or (B, N, 3) float tensor, mm, roughly uniform samples of
        the part's whole surface (both skins of every wall), N >= config.cloud_min_points.
    config : MeasureConfig (the ``cloud_*`` fields and the shared definitions).
    normals : optional tensor shaped like ``points``, outward unit normals; used
        for the volume only (divergence theorem). The points-only path is the
        main one.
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
        out, _ = _measure_one(x, config, nrm)
        outs.append(out)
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
