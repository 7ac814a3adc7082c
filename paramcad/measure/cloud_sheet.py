"""Per-point fields of a bare point cloud: the two-sheet quadric fit (torch).

Per point, on its ``cloud_k_fit`` nearest neighbours (a neighbourhood wider than
the wall, so it holds both skins of a thin wall; the far wall across a cavity
gated out) and in their PCA frame, w = Q(u, v) + s_j (h + eta . (u^2, uv, v^2))
is fitted by weighted linear least squares, s_j = +/-1 the skin of neighbour j.
Q is the mid-surface (curvature), 2 |h| the wall thickness. Also the
crease-corrected thickness field and the weighted band mean used by the
thickness quantiles. Definitions: docs/parameters.md. All lengths mm.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from paramcad.measure.definitions import DEFAULT_MEASURE_CONFIG, MeasureConfig

__all__ = ["cloud_fields", "cloud_neighbours"]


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


def cloud_neighbours(x: torch.Tensor, config: MeasureConfig = DEFAULT_MEASURE_CONFIG) -> dict[str, Any]:
    """The neighbour structure of :func:`cloud_fields` alone: ``tree`` (a cKDTree of ``x`` (N, 3))
    and ``idx`` (N, K) the K = max(cloud_k_fit, cloud_k_density + 1) nearest (row 0 = the point)."""
    from scipy.spatial import cKDTree

    n = x.shape[0]
    kmax = max(min(config.cloud_k_fit, n), min(config.cloud_k_density + 1, n))
    xn = x.detach().cpu().numpy()
    tree = cKDTree(xn)
    _, idx_np = tree.query(xn, k=kmax)
    idx_np = np.asarray(idx_np, dtype=np.int64).reshape(n, kmax)
    # make row 0 the point itself (duplicates may come first otherwise)
    idx_np[:, 0] = np.arange(n)
    return {"tree": tree, "idx": torch.from_numpy(idx_np).to(x.device)}


def cloud_fields(x: torch.Tensor, config: MeasureConfig = DEFAULT_MEASURE_CONFIG) -> dict[str, Any]:
    """Per-point fields of one cloud ``x`` (N, 3), mm (float64 recommended).

    Returns a dict: ``tau`` (N,) wall thickness mm (2 |h|); ``kappa`` (N,)
    min(|k_max|, clip) of the mid-surface at the point, mm^-1; ``rms`` (N,) RMS
    residual of the two-sheet fit, mm; ``keep`` (N,) bool, not a crease fit;
    ``area`` (N,) mid-surface area per point, mm^2; ``spacing`` (N,) mm;
    ``normal`` (N, 3) local PCA normal; ``idx`` (N, K) neighbour indices
    (row 0 = the point); ``fit_idx``, ``fit_w`` (N, k) the fit's neighbours and
    their 0/1 weights (the far wall across a cavity gated out, see
    ``_fit_neighbourhoods``); ``sheet`` a tuple (mu, e1, e2, e3, scale, beta, h, eta,
    label, own residual) describing every point's fit (detached under
    ``cloud_straight_through``).
    """
    cfg = config
    n = x.shape[0]
    k = min(cfg.cloud_k_fit, n)
    kd = min(cfg.cloud_k_density + 1, n)
    near = cloud_neighbours(x, cfg)
    tree, idx = near["tree"], near["idx"]
    xn = x.detach().cpu().numpy()
    idx_fit, wfit = _fit_neighbourhoods(xn, idx[:, :k].cpu().numpy(), cfg)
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


