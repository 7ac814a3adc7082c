"""B-spline bases and least-squares fits in numpy (the geometry OCCT receives).

Notation of Piegl & Tiller, *The NURBS Book* (2nd ed., 1997): degree p, n
poles, a clamped knot vector of n + p + 1 knots with p + 1 equal knots at each
end and uniform interior knots. :func:`basis_matrix` is algorithm A2.2
(the non-zero basis functions of a span, Cox-de Boor) vectorised over the
parameters. Fits minimise ``sum w_i |B(t_i) P - x_i|^2 + lambda |D2 P|^2``,
D2 the second differences of the poles (a discrete bending energy that also
fixes poles no data point reaches). Both fits are affine invariant: the
fitted poles are affine combinations of the data, so data on a plane give a
curve in that plane, data on a line a curve on that line.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "clamped_knots",
    "basis_matrix",
    "greville",
    "CurveFit",
    "fit_curve",
    "HeightField",
    "fit_height_field",
    "chord_parameters",
    "fitted_knots",
    "height_field_design",
    "solve_height_field",
]


def fitted_knots(params: np.ndarray, n: int, p: int) -> np.ndarray:
    """Clamped knots on [0, 1] for n poles placed by the data parameters.

    Piegl & Tiller eq. (9.68)-(9.69): with m parameters and d = m / (n - p),
    interior knot j is ``(1 - a) t[i - 1] + a t[i]``, i = int(j d), a = j d - i,
    so every knot span holds data (Schoenberg-Whitney) and the least-squares
    system stays well conditioned up to n = m (interpolation; then the knots
    are the averages of p consecutive parameters, eq. 9.8).
    """
    t = np.asarray(params, dtype=np.float64)
    m = len(t)
    if n >= m:
        inner = np.array([t[j : j + p].mean() for j in range(1, m - p)]) if m - p > 1 else np.empty(0)
    else:
        d = m / (n - p)
        inner = []
        for j in range(1, n - p):
            i = int(j * d)
            a = j * d - i
            inner.append((1 - a) * t[max(i - 1, 0)] + a * t[min(i, m - 1)])
        inner = np.array(inner)
    inner = np.clip(np.sort(inner), 1e-9, 1 - 1e-9)
    if len(inner) > 1:  # keep spans non-degenerate
        inner = np.maximum.accumulate(np.maximum(inner, np.arange(1, len(inner) + 1) * 1e-7))
    return np.concatenate([np.zeros(p + 1), inner, np.ones(p + 1)])


def clamped_knots(n: int, p: int, a: float = 0.0, b: float = 1.0) -> np.ndarray:
    """Full clamped uniform knot vector, (n + p + 1,), for n poles of degree p on [a, b]."""
    if n < p + 1:
        raise ValueError(f"{n} poles are too few for degree {p}")
    inner = np.linspace(a, b, n - p + 1)
    return np.concatenate([np.full(p, a), inner, np.full(p, b)])


def greville(knots: np.ndarray, p: int, n: int) -> np.ndarray:
    """Greville abscissae (n,): poles placed there reproduce the identity map."""
    if p == 0:
        return 0.5 * (knots[:n] + knots[1 : n + 1])
    return np.array([knots[i + 1 : i + p + 1].mean() for i in range(n)])


def basis_matrix(t: np.ndarray, knots: np.ndarray, p: int, n: int) -> np.ndarray:
    """Values of the n basis functions at the parameters t, (len(t), n).

    Parameters outside [knots[p], knots[n]] are clamped into it.
    """
    # np.minimum/np.maximum and one fancy-index store: this runs ~400,000 times a fit
    # (2,048-point knob) on a few dozen parameters, where np.clip's and put_along_axis's
    # overheads were a third of its time
    t = np.minimum(np.maximum(np.asarray(t, dtype=np.float64), knots[p]), knots[n])
    span = np.minimum(np.maximum(np.searchsorted(knots, t, side="right") - 1, p), n - 1)
    m = len(t)
    nb = np.empty((m, p + 1))
    nb[:, 0] = 1.0
    left = np.empty((p + 1, m))
    right = np.empty((p + 1, m))
    for j in range(1, p + 1):
        left[j] = t - knots[span + 1 - j]
        right[j] = knots[span + j] - t
        saved = np.zeros(m)
        for r in range(j):
            den = right[r + 1] + left[j - r]
            temp = nb[:, r] / np.where(den > 0, den, 1.0)
            nb[:, r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        nb[:, j] = saved
    out = np.zeros((m, n))
    out[np.arange(m)[:, None], span[:, None] - p + np.arange(p + 1)] = nb
    return out


def chord_parameters(points: np.ndarray) -> np.ndarray:
    """Chord-length parameters in [0, 1] of a polyline, (n,)."""
    d = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(d)])
    return s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(points))


def _second_differences(n: int) -> np.ndarray:
    if n < 3:
        return np.zeros((0, n))
    d = np.zeros((n - 2, n))
    i = np.arange(n - 2)
    d[i, i], d[i, i + 1], d[i, i + 2] = 1.0, -2.0, 1.0
    return d


@dataclass(frozen=True)
class CurveFit:
    """A clamped B-spline curve on [0, 1]: poles (n, d), knots (n + p + 1,), degree p."""

    poles: np.ndarray = field(repr=False)
    knots: np.ndarray = field(repr=False)
    degree: int

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Points at the parameters t, (len(t), d)."""
        return basis_matrix(t, self.knots, self.degree, len(self.poles)) @ self.poles


def fit_curve(
    points: np.ndarray,
    params: np.ndarray,
    n_poles: int,
    degree_cap: int = 3,
    weights: np.ndarray | None = None,
    smoothing: float = 1e-6,
    uniform: bool = False,
    tangents: tuple[np.ndarray | None, np.ndarray | None] | None = None,
) -> CurveFit:
    """Least-squares clamped B-spline through the first and last point exactly.

    points : (m, d) float, m >= 2; params : (m,) in [0, 1], increasing, 0 and 1
    at the ends; n_poles : 2 <= n_poles; degree ``min(degree_cap, n_poles - 1)``.
    The end poles are the end points (the curve interpolates them); the inner
    poles minimise the weighted residual plus ``smoothing * sum w`` times the
    squared second differences of all poles. Knots: :func:`fitted_knots`
    (``uniform=True``: uniform knots).
    tangents : optional (d_start, d_end) unit vectors (either may be None),
        used when n_poles >= 4: the second pole is ``P0 + a d_start`` and the
        second-last ``P_last - b d_end`` with free a, b (the curve leaves its
        ends along these directions when a, b > 0).
    """
    x = np.asarray(points, dtype=np.float64)
    t = np.asarray(params, dtype=np.float64)
    n = int(max(2, n_poles))
    p = int(min(degree_cap, n - 1))
    knots = clamped_knots(n, p) if uniform or n == 2 else fitted_knots(t, n, p)
    if n == 2:
        return CurveFit(np.stack([x[0], x[-1]]), knots, p)
    w = np.ones(len(x)) if weights is None else np.asarray(weights, dtype=np.float64)
    a = basis_matrix(t, knots, p, n)
    d2 = _second_differences(n)
    lam = np.sqrt(smoothing * w.sum())
    sw = np.sqrt(w)[:, None]
    ts = None if tangents is None or tangents[0] is None else np.asarray(tangents[0], dtype=np.float64)
    te = None if tangents is None or tangents[1] is None else np.asarray(tangents[1], dtype=np.float64)
    if (ts is None and te is None) or n < 4:
        rhs = x - np.outer(a[:, 0], x[0]) - np.outer(a[:, -1], x[-1])
        rhs_d = -(np.outer(d2[:, 0], x[0]) + np.outer(d2[:, -1], x[-1])) * lam
        m = np.vstack([a[:, 1:-1] * sw, d2[:, 1:-1] * lam])
        r = np.vstack([rhs * sw, rhs_d])
        inner, *_ = np.linalg.lstsq(m, r, rcond=None)
        return CurveFit(np.vstack([x[0], inner, x[-1]]), knots, p)
    # unknowns: a (if ts), b (if te), then the free poles (d coordinates each), coordinates stacked
    dim = x.shape[1]
    lo = 2 if ts is not None else 1
    hi = n - 2 if te is not None else n - 1  # free poles lo .. hi-1
    nfree = hi - lo
    nsc = int(ts is not None) + int(te is not None)
    cols = nsc + nfree * dim

    def system(basis: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = len(basis)
        mat = np.zeros((k * dim, cols))
        known = np.outer(basis[:, 0], x[0]) + np.outer(basis[:, -1], x[-1])
        if ts is not None:
            known += np.outer(basis[:, 1], x[0])
        if te is not None:
            known += np.outer(basis[:, -2], x[-1])
        for c in range(dim):
            rows = slice(c * k, (c + 1) * k)
            col = 0
            if ts is not None:
                mat[rows, col] = basis[:, 1] * ts[c]
                col += 1
            if te is not None:
                mat[rows, col] = -basis[:, -2] * te[c]
                col += 1
            for j in range(nfree):
                mat[rows, nsc + j * dim + c] = basis[:, lo + j]
        return mat, (target - known).T.reshape(-1)

    m1, r1 = system(a * sw, x * sw)
    m2, r2 = system(d2 * lam, np.zeros((len(d2), dim)))
    sol, *_ = np.linalg.lstsq(np.vstack([m1, m2]), np.concatenate([r1, r2]), rcond=None)
    poles = np.empty((n, dim))
    poles[0], poles[-1] = x[0], x[-1]
    col = 0
    if ts is not None:
        poles[1] = x[0] + sol[col] * ts
        col += 1
    if te is not None:
        poles[-2] = x[-1] - sol[col] * te
        col += 1
    poles[lo:hi] = sol[nsc:].reshape(nfree, dim)
    return CurveFit(poles, knots, p)


@dataclass(frozen=True)
class HeightField:
    """A B-spline height field h(u, v) over the box [u0, u1] x [v0, v1].

    heights : (nu, nv) control heights; knots_u, knots_v : full clamped knot
    vectors; degree_u, degree_v. With poles placed at the Greville abscissae
    the tensor-product surface ``(u, v, h(u, v))`` is exactly this graph.
    """

    heights: np.ndarray = field(repr=False)
    knots_u: np.ndarray = field(repr=False)
    knots_v: np.ndarray = field(repr=False)
    degree_u: int
    degree_v: int

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape  # type: ignore[return-value]

    @property
    def box(self) -> tuple[float, float, float, float]:
        nu, nv = self.shape
        return (float(self.knots_u[0]), float(self.knots_u[-1]), float(self.knots_v[0]), float(self.knots_v[-1]))

    def design(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        nu, nv = self.shape
        bu = basis_matrix(u, self.knots_u, self.degree_u, nu)
        bv = basis_matrix(v, self.knots_v, self.degree_v, nv)
        return (bu[:, :, None] * bv[:, None, :]).reshape(len(bu), nu * nv)

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        nu, nv = self.shape
        bu = basis_matrix(u, self.knots_u, self.degree_u, nu)
        bv = basis_matrix(v, self.knots_v, self.degree_v, nv)
        return np.einsum("ki,ij,kj->k", bu, self.heights, bv)

    def grid_uv(self) -> tuple[np.ndarray, np.ndarray]:
        """Greville abscissae in u (nu,) and v (nv,)."""
        nu, nv = self.shape
        return greville(self.knots_u, self.degree_u, nu), greville(self.knots_v, self.degree_v, nv)


def height_field_design(
    u: np.ndarray, v: np.ndarray, box: tuple[float, float, float, float], nu: int, nv: int, degree_cap: int = 3
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Design matrix (m, nu nv) of the data parameters, and the knots and degrees."""
    u0, u1, v0, v1 = box
    pu = int(min(degree_cap, nu - 1))
    pv = int(min(degree_cap, nv - 1))
    ku = clamped_knots(nu, pu, u0, u1)
    kv = clamped_knots(nv, pv, v0, v1)
    bu = basis_matrix(u, ku, pu, nu)
    bv = basis_matrix(v, kv, pv, nv)
    return (bu[:, :, None] * bv[:, None, :]).reshape(len(u), nu * nv), ku, kv, pu, pv


def _divided_differences(g: np.ndarray, order: int) -> np.ndarray:
    """First or second divided differences on the abscissae g, scaled by the mean
    spacing (to the power ``order``): they vanish on linear data exactly, also
    where the Greville abscissae of a clamped knot vector crowd at the ends."""
    n = len(g)
    h = np.diff(g)
    mean = float(h.mean()) if len(h) else 1.0
    if order == 1:
        if n < 2:
            return np.zeros((0, n))
        d = np.zeros((n - 1, n))
        i = np.arange(n - 1)
        d[i, i], d[i, i + 1] = -1.0 / h, 1.0 / h
        return d * mean
    if n < 3:
        return np.zeros((0, n))
    d = np.zeros((n - 2, n))
    i = np.arange(n - 2)
    a, b = 1.0 / h[:-1], 1.0 / h[1:]
    d[i, i], d[i, i + 1], d[i, i + 2] = a, -(a + b), b
    return d * mean * mean


def _bending(nu: int, nv: int, gu: np.ndarray | None = None, gv: np.ndarray | None = None) -> np.ndarray:
    """D^T D of the second divided differences of the control net along u, along
    v and the mixed ones (abscissae: the Greville points, default uniform)."""
    gu = np.arange(nu, dtype=np.float64) if gu is None else gu
    gv = np.arange(nv, dtype=np.float64) if gv is None else gv
    du = np.kron(_divided_differences(gu, 2), np.eye(nv))
    dv = np.kron(np.eye(nu), _divided_differences(gv, 2))
    if nu >= 2 and nv >= 2:
        duv = np.kron(_divided_differences(gu, 1), _divided_differences(gv, 1)) * np.sqrt(2.0)
    else:
        duv = np.zeros((0, nu * nv))
    pen = np.vstack([du, dv, duv])
    return pen.T @ pen


def solve_height_field(
    design: np.ndarray, h: np.ndarray, weights: np.ndarray, bending: np.ndarray, smoothing: float
) -> np.ndarray:
    """Control heights (P,) minimising the weighted residual plus the bending penalty."""
    aw = design * weights[:, None]
    lhs = design.T @ aw + (smoothing * float(weights.sum())) * bending
    lhs[np.diag_indices_from(lhs)] += 1e-12 * float(np.trace(lhs)) / len(lhs)
    return np.linalg.solve(lhs, aw.T @ h)


def fit_height_field(
    u: np.ndarray,
    v: np.ndarray,
    h: np.ndarray,
    weights: np.ndarray,
    box: tuple[float, float, float, float],
    nu: int,
    nv: int,
    degree_cap: int = 3,
    smoothing: float = 1e-4,
) -> HeightField:
    """Weighted least-squares B-spline height field with a bending penalty.

    u, v, h, weights : (m,) float; box : (u0, u1, v0, v1) containing the data.
    Minimises ``sum w_i (h(u_i, v_i) - h_i)^2 + smoothing * sum w *
    (|D2u H|^2 + |D2v H|^2 + 2 |Duv H|^2)`` over the control heights H
    (second differences of the control net along u, along v and mixed),
    by the normal equations (P x P, P = nu nv).
    """
    a, ku, kv, pu, pv = height_field_design(u, v, box, nu, nv, degree_cap)
    bend = _bending(nu, nv, greville(ku, pu, nu), greville(kv, pv, nv))
    sol = solve_height_field(a, h, weights, bend, smoothing)
    return HeightField(sol.reshape(nu, nv), ku, kv, pu, pv)
