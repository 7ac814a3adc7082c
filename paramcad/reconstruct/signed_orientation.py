"""Normal orientation for thin-walled parts: a signed graph with wall-side priors.

Hoppe's MST propagation (:func:`paramcad.reconstruct.normals.orient_normals`)
fails on thin walls: at a rim the tree walks from one skin to the other and
half the signs come out wrong (measured on the shell families: 46-52 % wrong
signs at 2,048 and at 25,000 points). This module adds the information MST
does not use.

1. **Wall-side prior.** Where both skins of a wall fall in a point's
   neighbourhood, the neighbours of the other skin have (a) normals parallel to
   its own and (b) signed offsets ``(p_j - p_i) . n_i`` well away from zero, all
   on one side: the material side. The outward normal points away from them.
   Per point this gives a sign ``u_i`` and a confidence ``c_i`` in [0, 1]
   (share of agreeing votes times ``min(1, votes / 3)``). Neighbours across a
   crease are not parallel and do not vote, so edges of solids give no prior.
2. **Signed graph.** kNN edges between points on one sheet (weight
   ``w_ij = |n_i . n_j| exp(-(tilt_ij / tilt_scale)^2)``, tilt as in
   ``normals.py``) want ``s_i = sign(n_i . n_j) s_j``. Relaxing the signs
   ``s_i in {-1, 1}`` to reals, the energy

       E(x) = sum_ij w_ij (x_i - sigma_ij x_j)^2 + mu sum_i c_i (x_i - u_i)^2

   is minimised by one sparse linear solve ``(D - W_sigma + mu C) x = mu C u``
   (a signed Laplacian, positive definite once every component has a prior;
   a 1e-6 ridge keeps it so). The signs are ``sign(x)``.
3. Components of the graph with almost no prior take the MST result; every
   component is finally flipped outward by the divergence score; and the whole
   answer is compared with plain MST on the violated edge weight: the signed
   result is returned where it violates at least 4 % less, and no more of the
   prior than MST (a solve that contradicts its own prior has gone astray: a
   25,000-point knob, seed 4003, 42 % right, 15 % less edge weight, twice MST's
   prior violation), MST otherwise. The prior is left out of the edge-weight
   comparison because it can be wrong: across a groove (two parallel faces with air, not material, between)
   it points the normals the wrong way. On a 25,000-point control knob (seed
   4001) it was right on 58 % of the points it was confident on, the signed
   result had 50 % wrong signs against MST's 0.3 %, and the comparison with the
   prior in it chose the signed one: Poisson's surface fell apart (156
   components, not watertight). The margin: on the knob of seed 4002 (signed
   78 % right, MST 98 %) the signed result violated 2.6 % less edge weight;
   where the signed result was the better one on the 42 benchmark clouds of
   docs/reconstruct.md it violated 6.7-93 % less.

Measured on the seven families (2 parts each, ``docs/reconstruct.md``):
wrong signs at 25,000 points 0.00-0.06 (MST: up to 0.52), at 2,048 points on
the brackets and knobs 0.03-0.10 (MST: 0.46-0.50); the shells at 2,048 points
(walls thinner than the spacing) stay hard.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix, diags
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from paramcad.errors import PointCloudError
from paramcad.reconstruct.outliers import validate_points

__all__ = ["wall_side_prior", "orient_normals_signed"]

SPACING_K = 6  # neighbours whose median distance is a point's spacing for the wall-side votes
NOISE_GUARD = 2.0  # a vote's offset must pass this x the 30th percentile of the neighbours' |offsets|
GUARD_CAP = 0.35  # ... capped at this x the spacing (where most neighbours lie on the other skin)


def _wall_votes(
    pts: np.ndarray,
    nrm: np.ndarray,
    dist: np.ndarray,
    idx: np.ndarray,
    k: int,
    parallel_deg: float = 30.0,
    offset_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Signed offsets (n, k) of the first ``k`` neighbours along n_i, mm, and which of
    them lie on the other skin of a wall (n, k) bool: normal within ``parallel_deg`` of
    +-n_i and offset above ``offset_fraction`` x the point's spacing, the median distance
    of its ``SPACING_K`` nearest neighbours, and above ``NOISE_GUARD`` x the 30th
    percentile of the k neighbours' |offsets| (the scatter of its own sheet: noise and
    curvature), that guard capped at ``GUARD_CAP`` x the spacing (a point whose
    neighbours lie mostly on the other skin).

    Session 5: the spacing was the median distance of all k (16) neighbours and the
    fraction 0.35. Where the point spacing exceeds the wall (2,048 points on a 190 mm
    radome: 3.5 mm against 2 mm), that threshold (~3.8 mm) lay above the other skin's
    offsets (median 1.6 mm) and no neighbour voted. With 6 neighbours and 0.25, on the 70
    benchmark clouds, the parts with fewer than 70 % of the signs right went from 14 to 0
    (mean share right 0.84 -> 0.915), but noise of 0.2 mm on a 2,048-point sphere then
    voted too (9 wrong signs) and the knobs lost (median 0.925 -> 0.886). With the noise
    guard (capped) the sphere is right again, no part is below 70 %, mean 0.916, knob
    median 0.901, radome 0.728 -> 0.951, hub cap 0.825 -> 0.930.

    dist, idx : (n, >= k + 1) from a kNN query of ``pts`` on itself (column 0: the point).
    """
    nb = idx[:, 1 : k + 1]
    off = np.einsum("nkj,nj->nk", pts[nb] - pts[:, None], nrm)
    spacing = np.median(dist[:, 1 : min(SPACING_K, k) + 1], axis=1)
    scatter = np.minimum(NOISE_GUARD * np.percentile(np.abs(off), 30, axis=1), GUARD_CAP * spacing)
    threshold = np.maximum(offset_fraction * spacing, scatter)
    parallel = np.abs(np.einsum("nkj,nj->nk", nrm[nb], nrm)) > np.cos(np.radians(parallel_deg))
    return off, parallel & (np.abs(off) > threshold[:, None])


def _prior_from_votes(off: np.ndarray, votes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n_pos = (votes & (off > 0)).sum(axis=1)
    n_neg = (votes & (off < 0)).sum(axis=1)
    total = n_pos + n_neg
    conf = np.abs(n_pos - n_neg) / np.maximum(total, 1) * np.minimum(1.0, total / 3.0)
    return np.where(n_pos > n_neg, -1.0, 1.0), conf


def wall_side_prior(
    points: np.ndarray,
    normals: np.ndarray,
    k: int = 16,
    parallel_deg: float = 30.0,
    offset_fraction: float = 0.25,
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point outward sign from the other skin of a thin wall.

    points : (n, 3) float, mm; normals : (n, 3) unit, any signs.
    k : neighbours examined; parallel_deg : a neighbour votes when its normal is
    within this angle of n_i (or of -n_i); offset_fraction : ... and when its
    offset along n_i exceeds this fraction of the point's spacing (:func:`_wall_votes`).
    Returns (u (n,) in {-1, +1}: multiply n_i by u_i to point away from the
    other skin; confidence (n,) in [0, 1], 0 where no neighbour votes).
    """
    pts = validate_points(points, min_points=k + 1)
    nrm = np.asarray(normals, dtype=np.float64)
    if nrm.shape != pts.shape:
        raise PointCloudError(f"normals: expected shape {pts.shape}, got {nrm.shape}")
    dist, idx = cKDTree(pts).query(pts, k=k + 1)
    return _prior_from_votes(*_wall_votes(pts, nrm, dist, idx, k, parallel_deg, offset_fraction))


def orient_normals_signed(
    points: np.ndarray,
    normals: np.ndarray,
    k: int = 10,
    prior_k: int = 16,
    tilt_scale: float = 0.3,
    prior_weight: float = 1.0,
    min_edge_weight: float = 0.05,
    min_component_prior: float = 3.0,
    mst_k: int = 8,
    gamma: float = 1.0,
    compare_mst: bool = True,
    cross_wall: bool = True,
    mst_margin: float = 0.04,
) -> tuple[np.ndarray, dict]:
    """Orient ``normals`` outward with the signed graph and wall-side priors (module docstring).

    points : (n, 3) float, mm; normals : (n, 3) unit, any signs.
    k : neighbours of the signed graph; prior_k : of :func:`wall_side_prior`;
    tilt_scale : edge-tilt scale of the edge weight; prior_weight : mu;
    min_edge_weight : lighter edges are dropped (they join sheets across creases);
    min_component_prior : a graph component with less total prior confidence takes the MST signs;
    mst_k, gamma : the MST fallback's graph (:func:`orient_normals`).
    compare_mst : return the MST result unless the signed one violates less edge weight by more
        than ``mst_margin`` (a share of MST's) and no more prior (False: never MST).
    Returns (oriented (n, 3) normals, info) with keys ``method`` ("signed" or
    "mst", by the rule of ``compare_mst``), ``energy_signed``, ``energy_mst``
    (their violated edge weights), ``prior_signed``, ``prior_mst`` (violated prior
    confidence x mu, not compared), ``prior_cover`` (share of points with confidence > 0.3), ``components``,
    ``flipped_components`` and ``scores`` (as :func:`orient_normals`).
    """
    from paramcad.reconstruct.normals import _score, orient_normals

    pts = validate_points(points, min_points=max(k, prior_k) + 1)
    nrm = np.array(normals, dtype=np.float64, copy=True)
    if nrm.shape != pts.shape or not np.all(np.isfinite(nrm)):
        raise PointCloudError(f"normals: expected finite shape {pts.shape}, got {nrm.shape}")
    n = pts.shape[0]
    mst, mst_info = orient_normals(pts, nrm, k=mst_k, gamma=gamma)
    dist, idx = cKDTree(pts).query(pts, k=max(k, prior_k) + 1)  # one query for the prior and the graph
    u, conf = _prior_from_votes(*_wall_votes(pts, nrm, dist, idx, prior_k))

    rows = np.repeat(np.arange(n), k)
    cols = idx[:, 1 : k + 1].ravel()
    e = pts[cols] - pts[rows]
    elen = np.maximum(np.linalg.norm(e, axis=1), 1e-12)
    dot = np.einsum("ij,ij->i", nrm[rows], nrm[cols])
    tilt = (np.abs(np.einsum("ij,ij->i", e, nrm[rows])) + np.abs(np.einsum("ij,ij->i", e, nrm[cols]))) / (2 * elen)
    w = np.abs(dot) * np.exp(-((tilt / tilt_scale) ** 2))
    sigma = np.sign(dot)
    if cross_wall:
        # an edge to the other skin of a wall (a wall-side voter among the k) wants opposite normals
        across = _wall_votes(pts, nrm, dist, idx, k)[1].ravel()
        w = np.where(across, np.abs(dot), w)
        sigma = np.where(across, -sigma, sigma)
    keep = w > min_edge_weight
    rows, cols, w, sigma = rows[keep], cols[keep], w[keep], sigma[keep]

    adj = coo_matrix((w, (rows, cols)), shape=(n, n)).tocsr()
    adj = (adj + adj.T) * 0.5
    signed = coo_matrix((w * sigma, (rows, cols)), shape=(n, n)).tocsr()
    signed = (signed + signed.T) * 0.5
    system = diags(np.asarray(adj.sum(axis=1)).ravel() + prior_weight * conf + 1e-6) - signed
    x = spsolve(system.tocsc(), prior_weight * conf * u)
    out = nrm * np.where(x >= 0, 1.0, -1.0)[:, None]

    ncomp, labels = connected_components(adj, directed=False)
    prior_mass = np.bincount(labels, weights=conf, minlength=ncomp)
    weak = prior_mass[labels] < min_component_prior
    out[weak] = mst[weak]
    area = np.maximum(dist[:, k], 1e-12) ** 2
    flipped, scores = 0, []
    for comp in range(ncomp):
        m = labels == comp
        s = _score(pts[m], out[m], area[m])
        if s < 0:
            out[m] = -out[m]
            flipped += 1
        scores.append(abs(s))

    def violated(o: np.ndarray) -> tuple[float, float]:
        """(violated edge weight, violated prior confidence x mu) of the orientation o."""
        sg = np.sign(np.einsum("ij,ij->i", o, nrm))
        return float(np.sum(w * (sg[rows] * sg[cols] * sigma < 0))), float(prior_weight * np.sum(conf * (sg != u)))

    (e_signed, p_signed), (e_mst, p_mst) = violated(out), violated(mst)
    info = {"energy_signed": e_signed, "energy_mst": e_mst, "prior_signed": p_signed, "prior_mst": p_mst,
            "prior_cover": float(np.mean(conf > 0.3))}
    if compare_mst and (e_signed >= (1.0 - mst_margin) * e_mst or p_signed > p_mst):
        return mst, {**mst_info, **info, "method": "mst"}
    return out, {**info, "method": "signed", "components": int(ncomp), "flipped_components": flipped,
                 "scores": scores}
