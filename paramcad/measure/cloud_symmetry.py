"""Mirror symmetry of a bare point cloud (torch): the mirrored-point distance,
Gauss-Newton refinement of a mirror plane, and the best refined candidate plane.

Definitions: docs/parameters.md, section 4. All lengths mm.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from paramcad.measure.cloud_sheet import _sg
from paramcad.measure.definitions import MeasureConfig

__all__: list[str] = []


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
    x: torch.Tensor, nrm: torch.Tensor, off: torch.Tensor, f: dict[str, Any], config: MeasureConfig,
    iters: int | None = None,
) -> tuple[torch.Tensor, torch.Tensor, float]:
    """Gauss-Newton refinement of a mirror plane, see docs/parameters.md.

    Minimises sum_i w_i (m_j . (R(x_i) - q_j))^2 over the plane, m_j the normal of
    the matched neighbour, with robust weights exp(-d^2 / b^2) and a bandwidth
    b shrinking from 4 h to h over ``iters`` steps (default ``symmetry_refine_iters``).
    Returns the plane's normal (3,), offset () and its point-to-plane mirror score
    on the subsample at the last step (a float).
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
    iters = config.symmetry_refine_iters if iters is None else iters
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


def _rough_scores(
    x: torch.Tensor, planes: list[tuple[torch.Tensor, torch.Tensor]], f: dict[str, Any], config: MeasureConfig
) -> torch.Tensor:
    """Unrefined point-to-plane mirror scores (M,) of the planes (normal (3,), offset ()) on every
    ``len(x) // cloud_refine_points``-th point of ``x`` (N, 3); no gradient."""
    h = config.symmetry_bandwidth
    sub = x.detach()[:: max(1, x.shape[0] // config.cloud_refine_points)]
    with torch.no_grad():
        return torch.stack([torch.exp(-_mirror_dist2(sub, n.detach(), torch.as_tensor(d).detach(), f, config, k=4,
                                                     skin=False)[0] / h**2).mean() for n, d in planes])


def _symmetry(
    x: torch.Tensor, c: torch.Tensor, cands: torch.Tensor, f: dict[str, Any], config: MeasureConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mirror scores (M,) of the refined candidate planes through the centroid
    (normals ``cands`` (M, 3), see ``mirror_plane_normals``), their normals (M, 3)
    and offsets (M,), mm (the plane {y : n . y = offset}).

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
    rough = _rough_scores(x, [(n, d) for n, d in zip(n0s, d0s)], f, config)
    scores: list[torch.Tensor | None] = [None] * m
    normals: list[torch.Tensor] = list(n0s)
    offsets: list[torch.Tensor] = list(d0s)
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
        normals[i], offsets[i] = n_, d_
        if sub_score < best_sub - config.symmetry_prune_refined:  # cannot win: not rescored
            scores[i] = torch.tensor(sub_score, dtype=x.dtype)
            continue
        d2, _, _ = _mirror_dist2(x, n_, d_, f, config)
        scores[i] = torch.exp(-d2 / h**2).mean()
    return (torch.stack([sc for sc in scores if sc is not None]), torch.stack(normals),
            torch.stack([torch.as_tensor(d, dtype=x.dtype) for d in offsets]))


def _tracked_symmetry(
    x: torch.Tensor, c: torch.Tensor, axes: torch.Tensor, plane: tuple[torch.Tensor, float, torch.Tensor],
    f: dict[str, Any], config: MeasureConfig, iters: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The mirror score of one plane carried over from a nearby cloud (the previous reverse step
    of a sampling run), as ``_symmetry`` returns it for M = 1.

    ``plane`` = (normal (3,), offset from the centroid along it, mm, the normal in that cloud's
    principal frame (3,)). Two starts through this cloud's centroid ``c``: the normal as it was,
    and the same normal in this cloud's principal frame ``axes`` (3, 3) (it follows a rotation
    of the part, which the Gauss-Newton steps undo slowly on a plate: the in-plane residuals
    hardly see a turn about the plate's normal); the one with the higher unrefined score on the
    refinement subsample is refined by ``iters`` Gauss-Newton steps (bandwidth 4 h -> h) and
    scored on all points. No candidate search: about a fifth of ``_symmetry``'s cost.
    """
    h = config.symmetry_bandwidth
    n_world = plane[0].to(x.dtype)
    n_frame = plane[2].to(x.dtype) @ axes.detach()
    starts = [n_world]
    if float(torch.abs(n_world @ n_frame)) < 1.0 - 1e-6:
        starts.append(n_frame / n_frame.norm())
    if len(starts) > 1:
        rough = _rough_scores(x, [(n, c.detach() @ n + plane[1]) for n in starts], f, config)
        starts = [starts[int(torch.argmax(rough))]]
    n0 = _sg(starts[0], config)
    d0 = c @ n0 + plane[1]
    if config.cloud_straight_through:
        d0 = d0.detach()
    n_, d_, _ = _refine_plane(x, n0, d0, f, config, iters=iters)
    d2, _, _ = _mirror_dist2(x, n_, d_, f, config)
    return torch.exp(-d2 / h**2).mean()[None], n_[None], torch.as_tensor(d_, dtype=x.dtype)[None]
