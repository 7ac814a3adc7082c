"""Analytic test clouds for the reconstruct stage (sphere, torus, thin-walled box shell).

Used by the tests and by the Poisson benchmark in ``docs/reconstruct.md``; not
part of the public API. Every sampler returns ``(points, normals, truth)``:

points  : (n, 3) float, mm, on the true surface
normals : (n, 3) float, unit, outward true normals
truth   : callable ``(m, 3) mm -> (m,) mm`` unsigned distance to the true surface
          (exact: closed form for sphere/torus, point-to-triangle for the shell)
"""

from __future__ import annotations

from typing import Callable

import numpy as np

Sample = tuple[np.ndarray, np.ndarray, Callable[[np.ndarray], np.ndarray]]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def sphere(n: int, radius: float = 40.0, seed: int = 0) -> Sample:
    """Uniform sample of a sphere of ``radius`` mm centred at the origin."""
    rng = np.random.default_rng(seed)
    nrm = _unit(rng.normal(size=(n, 3)))
    return radius * nrm, nrm, lambda q: np.abs(np.linalg.norm(q, axis=1) - radius)


def torus(n: int, major: float = 40.0, minor: float = 12.0, seed: int = 0) -> Sample:
    """Area-uniform sample of a torus about z (rejection on the area element)."""
    rng = np.random.default_rng(seed)
    u_all, v_all = [], []
    while sum(len(u) for u in u_all) < n:
        u = rng.uniform(0, 2 * np.pi, 2 * n)
        v = rng.uniform(0, 2 * np.pi, 2 * n)
        keep = rng.uniform(0, 1, 2 * n) < (major + minor * np.cos(v)) / (major + minor)
        u_all.append(u[keep])
        v_all.append(v[keep])
    u = np.concatenate(u_all)[:n]
    v = np.concatenate(v_all)[:n]
    nrm = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], axis=1)
    ctr = np.stack([major * np.cos(u), major * np.sin(u), np.zeros_like(u)], axis=1)

    def dist(q: np.ndarray) -> np.ndarray:
        rho = np.hypot(q[:, 0], q[:, 1])
        return np.abs(np.hypot(rho - major, q[:, 2]) - minor)

    return ctr + minor * nrm, nrm, dist


_SHELL_CACHE: dict[tuple[float, float, float, float], tuple[np.ndarray, np.ndarray]] = {}


def box_shell_mesh(
    size: tuple[float, float, float] = (120.0, 60.0, 20.0), wall: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of an open-top box shell (build123d ``offset``), mm.

    ``Box(*size)`` hollowed inward by ``wall`` with the top (+z) face removed;
    the tessellation is exact for planar faces. Cached per argument set.
    """
    key = (*size, wall)
    if key not in _SHELL_CACHE:
        from build123d import Axis, Box, offset  # lazy: ~1.5 s, ~390 MB

        b = Box(*size)
        s = offset(b, amount=-wall, openings=b.faces().sort_by(Axis.Z)[-1])
        verts, tris = s.tessellate(1e-3)
        v = np.array([[p.X, p.Y, p.Z] for p in verts], dtype=float)
        f = np.array(tris, dtype=np.int64)
        _SHELL_CACHE[key] = (v, f)
    return _SHELL_CACHE[key]


def box_shell(
    n: int,
    size: tuple[float, float, float] = (120.0, 60.0, 20.0),
    wall: float = 2.0,
    seed: int = 0,
) -> Sample:
    """Area-uniform sample of the thin-walled shell from :func:`box_shell_mesh`.

    ``truth`` is the exact point-to-triangle distance (the faces are planar, so
    the tessellation is the true surface).
    """
    import trimesh

    v, f = box_shell_mesh(size, wall)
    mesh = trimesh.Trimesh(v, f, process=True)  # merge the per-face vertices
    if mesh.volume < 0:
        mesh.invert()
    pts, fid = trimesh.sample.sample_surface(mesh, n, seed=seed)
    nrm = mesh.face_normals[fid]

    def dist(q: np.ndarray) -> np.ndarray:
        return np.asarray(trimesh.proximity.closest_point(mesh, np.asarray(q, float))[1])

    return np.asarray(pts), np.asarray(nrm), dist
