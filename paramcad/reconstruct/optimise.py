"""Constrained mesh optimisation, paper section II.D.2 (Formulas 12-15), in torch.

Only vertex positions move; faces (so topology: watertight, manifold) are kept.
The objective, Formula 15::

    L_opt = L_geo + lambda1 * L_sym + lambda2 * L_int            (lambda1 = 0.5, lambda2 = 0.3)

Formula 12, geometric consistency, summed over the vertices p::

    L_geo = sum_p alpha (kappa(p) - kappa*)^2 + beta (tau(p) - tau*)^2   (alpha = 0.6, beta = 0.4)

* ``kappa(p)``: signed discrete mean curvature, 1/mm, from the cotangent
  Laplacian (Meyer, Desbrun, Schroeder & Barr 2003)::

      (L v)_i = 1 / (2 A_i) * sum_j (cot a_ij + cot b_ij) (v_j - v_i) = -2 H_i n_i
      kappa_i = -(L v)_i . n_i / 2

  with ``A_i`` the barycentric area (a third of the incident face areas) and
  ``n_i`` the area-weighted vertex normal. A sphere of radius R with outward
  faces has kappa = +1/R. Cotangents are clamped to [-cot_clamp, cot_clamp] so
  a sliver cannot blow the gradient up.
* ``tau(p)``: local wall thickness, mm, along the inward normal to the opposite
  surface, found by nearest neighbours: each vertex i is matched to the vertex
  j nearest to it in the 6-D space ``(v, s n)`` when queried at
  ``(v_i, -s n_i)`` (``s`` large: opposite-facing vertices win), and kept if
  ``n_i . n_j < -0.5``, ``tau_i = (v_i - v_j) . n_i > 0`` and the lateral offset
  is below ``tau_i`` (a 45 deg cone) and ``tau_i <= tau_max`` (default
  2 tau*: a place twice as thick as the target is not a wall of that target). Then
  ``tau_i = (v_i - v_j) . n_i`` with the normal held fixed in the gradient.
  Vertices without such a partner do not enter the thickness term.

Formula 13, symmetry about a plane with reflection R; the correspondence of a
mirrored vertex is its nearest mesh vertex ``pi(i)``::

    L_sym = sum_i || R(v_i) - v_pi(i) ||^2

Formula 14, interface faces F_int (given, or the faces within ``interface_angle``
of n* at the start) and their unit normals n_f::

    L_int = sum_{f in F_int} (1 - n_f . n*)

Update: plain gradient descent, ``v <- v - step * grad L_opt`` (paper: step
1e-4, 500 iterations). Guards, all ours:

* each vertex moves at most ``max_move`` x the mean edge length per step;
* trust region on orientation: a face may turn at most ``max_turn_step`` deg
  (5) in one step and ``max_turn_total`` deg (60) from where it started; the
  step of the vertices of a face that would turn further is halved (up to 8
  times, then zeroed). Without it the curvature term folds the mesh at sharp
  edges: measured on a 20 x 20 x 2 mm box, kappa* = 0, paper step, 150 steps:
  238 intersecting face pairs; with it, none. (Sum kappa^2 is a fourth-order
  flow; explicit steps are only stable for tiny steps at fine edges.)
* backtracking: every ``check_every`` steps (50) and at the end the mesh is
  tested for self-intersections; if any, the vertices go back to the last
  clean checkpoint and the step is halved (at most ``max_backtracks`` times,
  then the loop stops). The trust region alone is not enough: on a tilted
  20 x 20 x 2 mm slab the curvature term still crossed faces of the 2 mm side
  strip within 10 steps, and on the 2 mm shell (150k faces) thickness +
  symmetry + interface left one crossing pair after 100 steps;
* the correspondences (thickness partners, mirror neighbours) are recomputed
  every ``refresh_every`` steps (they are not differentiable).
Convergence: stop when the relative decrease of L_opt stays below ``rtol`` for
``patience`` consecutive steps. After the loop the mesh is checked
(:func:`paramcad.reconstruct.checks.check_mesh`: watertight, manifold, outward,
no self-intersections); a failure raises GeometryError.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from paramcad.errors import GeometryError

__all__ = [
    "OptimiseTargets",
    "mean_curvature",
    "vertex_normals",
    "face_normals",
    "thickness_partners",
    "reflect",
    "detect_symmetry_plane",
    "loss_terms",
    "optimise_mesh",
]


@dataclass(frozen=True)
class OptimiseTargets:
    """What the constraint-embedding stage asks of the mesh (None = term off).

    kappa           : target mean curvature kappa*, 1/mm (scalar or (V,) array)
    tau             : target thickness tau*, mm (scalar or (V,) array)
    tau_max         : ignore thicker places than this, mm (None: 2 x max(tau*),
                      so the width of a box is not taken for a wall)
    plane           : symmetry plane ``(point (3,), normal (3,))`` mm, or
                      ``"detect"`` (see :func:`detect_symmetry_plane`)
    interface_normal: n*, (3,) direction of the interface faces
    interface_faces : (k,) face indices of F_int; None = faces within
                      ``interface_angle`` deg of n* at the start
    interface_angle : deg, for selecting F_int
    """

    kappa: Any = None
    tau: Any = None
    tau_max: float | None = None
    plane: Any = None
    interface_normal: Any = None
    interface_faces: Any = None
    interface_angle: float = 20.0

    def active(self) -> bool:
        return any(x is not None for x in (self.kappa, self.tau, self.plane, self.interface_normal))


def _torch():
    import torch

    return torch


def face_normals(v, f, unit: bool = True):
    """(F, 3) face normals of torch vertices ``v`` (V, 3) and faces ``f`` (F, 3) long."""
    torch = _torch()
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    n = torch.cross(b - a, c - a, dim=1)
    if unit:
        n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-30)
    return n


def vertex_normals(v, f):
    """(V, 3) unit area-weighted vertex normals (torch)."""
    torch = _torch()
    fn = face_normals(v, f, unit=False)  # length = 2 * area
    vn = torch.zeros_like(v)
    for k in range(3):
        vn = vn.index_add(0, f[:, k], fn)
    return vn / vn.norm(dim=1, keepdim=True).clamp_min(1e-30)


def mean_curvature(v, f, cot_clamp: float = 1e3):
    """Signed discrete mean curvature kappa_i = -(L v)_i . n_i / 2, 1/mm (torch, (V,)).

    Cotangent Laplacian with barycentric areas (module docstring).
    """
    torch = _torch()
    nv = v.shape[0]
    corners = [v[f[:, k]] for k in range(3)]
    area2 = torch.cross(corners[1] - corners[0], corners[2] - corners[0], dim=1).norm(dim=1)
    lap = torch.zeros_like(v)
    for k in range(3):
        # angle at corner k is opposite edge (k+1, k+2)
        i, j = (k + 1) % 3, (k + 2) % 3
        u = corners[i] - corners[k]
        w = corners[j] - corners[k]
        cot = (u * w).sum(dim=1) / area2.clamp_min(1e-30)
        cot = cot.clamp(-cot_clamp, cot_clamp)
        d = (corners[j] - corners[i]) * cot[:, None]
        lap = lap.index_add(0, f[:, i], d).index_add(0, f[:, j], -d)
    area = torch.zeros(nv, dtype=v.dtype).index_add(0, f.reshape(-1), (area2 / 6.0).repeat_interleave(3))
    lv = lap / (2.0 * area.clamp_min(1e-30))[:, None]
    return -(lv * vertex_normals(v, f)).sum(dim=1) / 2.0


def thickness_partners(
    vertices: np.ndarray, normals: np.ndarray, tau_max: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Opposite-surface partner of each vertex (module docstring), numpy.

    Returns (partner (V,) int, valid (V,) bool).
    """
    v = np.asarray(vertices, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    s = float(np.ptp(v, axis=0).max()) * 10.0 + 1.0
    tree = cKDTree(np.hstack([v, s * n]))
    _, j = tree.query(np.hstack([v, -s * n]), k=1)
    d = v - v[j]
    tau = np.einsum("ij,ij->i", d, n)
    lateral = np.linalg.norm(d - tau[:, None] * n, axis=1)
    valid = (np.einsum("ij,ij->i", n, n[j]) < -0.5) & (tau > 0) & (lateral <= tau)
    if tau_max is not None:
        valid &= tau <= tau_max
    return j, valid


def reflect(points, point, normal):
    """Mirror ``points`` (numpy or torch, (n, 3)) in the plane through ``point`` with ``normal``."""
    m = np.asarray(normal, dtype=np.float64)
    m = m / np.linalg.norm(m)
    c = np.asarray(point, dtype=np.float64)
    if not isinstance(points, np.ndarray):
        torch = _torch()
        mt = torch.as_tensor(m, dtype=points.dtype)
        ct = torch.as_tensor(c, dtype=points.dtype)
        return points - 2.0 * ((points - ct) @ mt)[:, None] * mt
    return points - 2.0 * ((points - c) @ m)[:, None] * m


def detect_symmetry_plane(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Best of the three principal planes through the area centroid.

    Candidates: planes through the area-weighted centroid normal to each
    principal axis of the area-weighted vertex covariance. Score: mean distance
    from a mirrored vertex to its nearest vertex, mm. Returns (point, unit
    normal, score) of the lowest score.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    t = v[f]
    a = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1) / 6.0
    w = np.zeros(v.shape[0])
    np.add.at(w, f.ravel(), np.repeat(a, 3))
    c = np.average(v, axis=0, weights=w)
    cov = ((v - c) * w[:, None]).T @ (v - c) / w.sum()
    _, axes = np.linalg.eigh(cov)
    tree = cKDTree(v)
    best = None
    for k in range(3):
        m = axes[:, k]
        score = float(tree.query(reflect(v, c, m))[0].mean())
        if best is None or score < best[2]:
            best = (c, m / np.linalg.norm(m), score)
    assert best is not None
    return best


def loss_terms(v, f, targets: OptimiseTargets, state: dict, alpha: float = 0.6, beta: float = 0.4,
               cot_clamp: float = 1e3) -> dict:
    """The four sums of the module docstring for torch vertices ``v`` (unweighted by lambda).

    ``state`` holds the correspondences (``partner``, ``valid``, ``mirror``,
    ``plane``, ``int_faces``) from :func:`_refresh`. Returns a dict of scalar
    tensors ``kappa`` (alpha-weighted), ``tau`` (beta-weighted), ``sym``, ``int``
    (absent terms are 0).
    """
    zero = v.sum() * 0.0
    out = {"kappa": zero, "tau": zero, "sym": zero, "int": zero}
    if targets.kappa is not None:
        kap = mean_curvature(v, f, cot_clamp)
        out["kappa"] = alpha * ((kap - state["kappa_star"]) ** 2).sum()
    if targets.tau is not None and state["valid"].any():
        vi = state["valid"]
        n_fixed = state["normals"][vi]
        tau = ((v[vi] - v[state["partner"][vi]]) * n_fixed).sum(dim=1)
        out["tau"] = beta * ((tau - state["tau_star"][vi]) ** 2).sum()
    if state.get("plane") is not None:
        c, m = state["plane"]
        out["sym"] = ((reflect(v, c, m) - v[state["mirror"]]) ** 2).sum()
    if state.get("int_faces") is not None and len(state["int_faces"]):
        fn = face_normals(v, f[state["int_faces"]])
        out["int"] = (1.0 - fn @ state["n_star"]).sum()
    return out


def _per_vertex(value, nv: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (nv,)).copy()
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"{name}: target must be finite")
    return arr


def _refresh(v_np: np.ndarray, f_np: np.ndarray, targets: OptimiseTargets, state: dict) -> None:
    torch = _torch()
    vt = torch.as_tensor(v_np)
    ft = torch.as_tensor(f_np)
    normals = vertex_normals(vt, ft).numpy()
    state["normals"] = torch.as_tensor(normals)
    if targets.tau is not None:
        partner, valid = thickness_partners(v_np, normals, state["tau_max"])
        state["partner"] = torch.as_tensor(partner)
        state["valid"] = torch.as_tensor(valid)
    if state.get("plane") is not None:
        c, m = state["plane"]
        state["mirror"] = torch.as_tensor(cKDTree(v_np).query(reflect(v_np, c, m))[1])


def _damp_turning(v, delta, f, fn_start, live, cos_step: float, cos_total: float,
                  halvings: int = 8):
    """Trust region on face orientation: halve the step of the vertices of every
    face that would turn more than the per-step or total limit (zero after
    ``halvings``). Faces of zero area at the start (``~live``) are not judged.
    Returns (delta, number of vertex steps damped)."""
    torch = _torch()
    fn_now = face_normals(v, f)
    damped = 0
    for h in range(halvings + 1):
        fn_new = face_normals(v - delta, f)
        bad = live & (((fn_new * fn_now).sum(1) < cos_step) | ((fn_new * fn_start).sum(1) < cos_total))
        if not bool(bad.any()):
            break
        verts = torch.unique(f[bad])
        damped += int(verts.numel())
        delta = delta.clone()
        delta[verts] = 0.0 if h == halvings else delta[verts] * 0.5
    return delta, damped


def optimise_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    targets: OptimiseTargets,
    alpha: float = 0.6,
    beta: float = 0.4,
    lambda_sym: float = 0.5,
    lambda_int: float = 0.3,
    step: float = 1e-4,
    iterations: int = 500,
    rtol: float = 1e-7,
    patience: int = 20,
    refresh_every: int = 10,
    max_move: float = 0.1,
    max_turn_step: float = 5.0,
    max_turn_total: float = 60.0,
    check_every: int = 50,
    max_backtracks: int = 4,
    cot_clamp: float = 1e3,
    threads: int = 1,
    check: bool = True,
) -> tuple[np.ndarray, dict]:
    """Gradient descent on L_opt (Formula 15) over the vertex positions.

    vertices : (V, 3) float, mm;  faces : (F, 3) int (unchanged)
    targets  : :class:`OptimiseTargets` (terms whose target is None are off)
    Returns (optimised vertices (V, 3) float64 mm, info) with info keys
    ``iterations``, ``converged``, ``history`` (list of dicts of the four
    weighted terms and ``total`` per step), ``initial`` and ``final`` (same for
    the first and the last geometry, with correspondences refreshed), ``plane``,
    ``interface_faces`` (count), ``damped_vertex_steps`` (trust-region
    halvings, summed over vertices), ``backtracks``, ``final_step`` and
    ``checks`` (report of :func:`check_mesh`, when ``check``).
    """
    torch = _torch()
    from paramcad.reconstruct.checks import check_mesh, self_intersecting_pairs

    v_np = np.array(vertices, dtype=np.float64)
    f_np = np.array(faces, dtype=np.int64, order="C")  # a writable copy for torch
    if v_np.ndim != 2 or v_np.shape[1] != 3 or f_np.ndim != 2 or f_np.shape[1] != 3:
        raise GeometryError(f"vertices/faces: expected (V, 3) and (F, 3), got {v_np.shape}, {f_np.shape}")
    if not (step > 0 and np.isfinite(step)):
        raise GeometryError(f"step: must be positive and finite, got {step}")
    if not (isinstance(iterations, (int, np.integer)) and iterations >= 0):
        raise GeometryError(f"iterations: must be an integer >= 0, got {iterations!r}")
    nv = v_np.shape[0]
    state: dict = {"plane": None, "int_faces": None}
    plane_info = None
    if targets.plane is not None:
        if isinstance(targets.plane, str):
            if targets.plane != "detect":
                raise GeometryError(f"plane: expected (point, normal) or 'detect', got {targets.plane!r}")
            c, m, score = detect_symmetry_plane(v_np, f_np)
            plane_info = {"point": c.tolist(), "normal": m.tolist(), "score_mm": score}
        else:
            c, m = (np.asarray(x, dtype=np.float64) for x in targets.plane)
            if c.shape != (3,) or m.shape != (3,) or not np.linalg.norm(m) > 0:
                raise GeometryError("plane: expected (point (3,), nonzero normal (3,))")
            m = m / np.linalg.norm(m)
            plane_info = {"point": c.tolist(), "normal": m.tolist()}
        state["plane"] = (c, m)
    if targets.interface_normal is not None:
        n_star = np.asarray(targets.interface_normal, dtype=np.float64)
        if n_star.shape != (3,) or not np.linalg.norm(n_star) > 0:
            raise GeometryError("interface_normal: expected a nonzero (3,) direction")
        n_star = n_star / np.linalg.norm(n_star)
        state["n_star"] = torch.as_tensor(n_star)
        if targets.interface_faces is not None:
            idx = np.asarray(targets.interface_faces, dtype=np.int64).ravel()
            if idx.size and (idx.min() < 0 or idx.max() >= f_np.shape[0]):
                raise GeometryError("interface_faces: face index out of range")
        else:
            fn0 = face_normals(torch.as_tensor(v_np), torch.as_tensor(f_np)).numpy()
            idx = np.flatnonzero(fn0 @ n_star >= np.cos(np.radians(targets.interface_angle)))
        state["int_faces"] = torch.as_tensor(idx)
    if targets.kappa is not None:
        state["kappa_star"] = torch.as_tensor(_per_vertex(targets.kappa, nv, "kappa"))
    if targets.tau is not None:
        tau_star = _per_vertex(targets.tau, nv, "tau")
        state["tau_star"] = torch.as_tensor(tau_star)
        state["tau_max"] = (2.0 * float(tau_star.max()) if targets.tau_max is None
                            else float(targets.tau_max))

    ft = torch.as_tensor(f_np)
    edges = v_np[f_np[:, [1, 2, 0]]] - v_np[f_np]
    move_cap = max_move * float(np.linalg.norm(edges, axis=2).mean())
    weights = {"kappa": 1.0, "tau": 1.0, "sym": lambda_sym, "int": lambda_int}

    def evaluate(vt) -> tuple[Any, dict]:
        terms = loss_terms(vt, ft, targets, state, alpha, beta, cot_clamp)
        total = sum(weights[k] * t for k, t in terms.items())
        rec = {k: float(weights[k] * t.detach()) for k, t in terms.items()}
        rec["total"] = float(total.detach())
        return total, rec

    old_threads = torch.get_num_threads()
    torch.set_num_threads(max(1, int(threads)))
    try:
        _refresh(v_np, f_np, targets, state)
        with torch.no_grad():
            _, initial = evaluate(torch.as_tensor(v_np))
        vt = torch.tensor(v_np, requires_grad=True)
        fn_raw = face_normals(torch.as_tensor(v_np), ft, unit=False)
        live = fn_raw.norm(dim=1) > 1e-12 * float(np.ptp(v_np, axis=0).max()) ** 2
        fn_start = fn_raw / fn_raw.norm(dim=1, keepdim=True).clamp_min(1e-300)
        cos_step = math.cos(math.radians(max_turn_step))
        cos_total = math.cos(math.radians(max_turn_total))
        damped = 0
        history: list[dict] = []
        converged = False
        calm = 0
        prev = None
        it = 0
        safe_v = v_np.copy()  # last state known to be free of self-intersections
        clean_now = True
        backtracks = 0
        cur_step = step
        for it in range(1, int(iterations) + 1):
            if it > 1 and (it - 1) % refresh_every == 0:
                _refresh(vt.detach().numpy(), f_np, targets, state)
                prev = None  # the loss jumps when correspondences change
            total, rec = evaluate(vt)
            history.append(rec)
            (grad,) = torch.autograd.grad(total, vt)
            with torch.no_grad():
                delta = cur_step * grad
                norm = delta.norm(dim=1, keepdim=True)
                delta = delta * torch.clamp(move_cap / norm.clamp_min(1e-300), max=1.0)
                delta, n_damped = _damp_turning(vt.detach(), delta, ft, fn_start, live,
                                                cos_step, cos_total)
                damped += n_damped
                vt -= delta
            clean_now = False
            if check_every and (it % check_every == 0 or it == iterations):
                now = vt.detach().numpy()
                if self_intersecting_pairs(now, f_np).shape[0]:
                    # back to the last clean state with half the step
                    backtracks += 1
                    cur_step *= 0.5
                    with torch.no_grad():
                        vt.copy_(torch.as_tensor(safe_v))
                    _refresh(safe_v, f_np, targets, state)
                    prev, calm, clean_now = None, 0, True
                    if backtracks > max_backtracks:
                        break
                    continue
                safe_v, clean_now = now.copy(), True
            if prev is not None:
                rel = (prev - rec["total"]) / max(abs(prev), 1e-300)
                calm = calm + 1 if 0 <= rel < rtol else 0
                if calm >= patience or rec["total"] == 0.0:
                    converged = True
                    break
            prev = rec["total"]
        if check_every and not clean_now:
            # stopped between checkpoints: keep the current state only if it is clean
            now = vt.detach().numpy()
            if self_intersecting_pairs(now, f_np).shape[0]:
                backtracks += 1
                with torch.no_grad():
                    vt.copy_(torch.as_tensor(safe_v))
        out = vt.detach().numpy().copy()
        _refresh(out, f_np, targets, state)
        with torch.no_grad():
            _, final = evaluate(torch.as_tensor(out))
    finally:
        torch.set_num_threads(old_threads)
    info: dict = {"iterations": it, "converged": converged, "history": history,
                  "damped_vertex_steps": damped, "backtracks": backtracks,
                  "final_step": cur_step,
                  "initial": initial, "final": final, "plane": plane_info,
                  "interface_faces": 0 if state.get("int_faces") is None else int(len(state["int_faces"]))}
    if check:
        info["checks"] = check_mesh(out, f_np, name="optimised mesh")
    return out, info
