"""Formulas 12-15: curvature and thickness measures, each term decreases, mesh stays valid."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from paramcad.errors import GeometryError
from paramcad.reconstruct.checks import check_mesh
from paramcad.reconstruct.optimise import (
    OptimiseTargets,
    detect_symmetry_plane,
    mean_curvature,
    optimise_mesh,
    reflect,
    thickness_partners,
)


def _slow_mean_curvature(v, f):
    nv = len(v)
    w = {}
    area = np.zeros(nv)
    normal = np.zeros((nv, 3))
    for tri in f:
        p = v[tri]
        fn = np.cross(p[1] - p[0], p[2] - p[0])
        for k in range(3):
            area[tri[k]] += np.linalg.norm(fn) / 6
            normal[tri[k]] += fn
            i, j = tri[(k + 1) % 3], tri[(k + 2) % 3]
            u, x = v[i] - v[tri[k]], v[j] - v[tri[k]]
            cot = (u @ x) / np.linalg.norm(np.cross(u, x))
            for a, b in ((i, j), (j, i)):
                w[(a, b)] = w.get((a, b), 0.0) + cot
    lap = np.zeros((nv, 3))
    for (a, b), c in w.items():
        lap[a] += c * (v[b] - v[a])
    lap /= 2 * area[:, None]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return -(lap * normal).sum(1) / 2


def _t(x):
    return torch.as_tensor(np.ascontiguousarray(x))


def test_mean_curvature_matches_slow_reference_on_irregular_mesh():
    s = trimesh.creation.icosphere(2, radius=3.0)
    rng = np.random.default_rng(0)
    v = s.vertices * (1 + 0.1 * rng.random((len(s.vertices), 1)))
    got = mean_curvature(_t(v), _t(s.faces)).numpy()
    np.testing.assert_allclose(got, _slow_mean_curvature(v, s.faces), rtol=1e-9, atol=1e-12)


def test_mean_curvature_of_sphere_is_inverse_radius():
    s = trimesh.creation.icosphere(4, radius=10.0)
    k = mean_curvature(_t(s.vertices), _t(s.faces)).numpy()
    assert k.mean() == pytest.approx(0.1, rel=1e-3)
    assert k.std() < 0.002
    # inward-facing faces flip the sign
    inward = mean_curvature(_t(s.vertices), _t(s.faces[:, ::-1])).numpy()
    assert inward.mean() == pytest.approx(-0.1, rel=1e-3)


def _slab(thickness=2.0, size=30.0, edge=1.0):
    box = trimesh.creation.box((size, size, thickness))
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=edge)
    return trimesh.Trimesh(v, f)  # merges the subdivided vertices


def test_thickness_partners_measure_a_slab():
    slab = _slab(2.0)
    j, valid = thickness_partners(slab.vertices, slab.vertex_normals, tau_max=4.0)
    tau = np.einsum("ij,ij->i", slab.vertices - slab.vertices[j], slab.vertex_normals)
    flat = np.abs(slab.vertex_normals[:, 2]) > 0.99
    assert valid[flat].mean() > 0.95
    np.testing.assert_allclose(tau[flat & valid], 2.0, atol=1e-9)
    assert not valid[np.abs(slab.vertex_normals[:, 0]) > 0.99].any()  # 30 mm > tau_max


def test_reflect_is_an_involution_and_torch_agrees():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(20, 3))
    c, m = np.array([1.0, 2.0, 3.0]), np.array([1.0, 1.0, 0.0])
    np.testing.assert_allclose(reflect(reflect(x, c, m), c, m), x, atol=1e-12)
    np.testing.assert_allclose(reflect(_t(x), c, m).numpy(), reflect(x, c, m), atol=1e-12)


def _bumped_sphere():
    s = trimesh.creation.icosphere(4, radius=10.0)
    v = s.vertices.copy()
    bump = np.exp(-(v[:, 1] ** 2 + v[:, 2] ** 2) / 8.0) * (v[:, 0] > 0)
    return v * (1 + 0.1 * bump)[:, None], s.faces


def test_detect_symmetry_plane_ignores_the_asymmetric_axis():
    v, f = _bumped_sphere()
    c, m, score = detect_symmetry_plane(v, f)
    assert abs(m[0]) < 1e-6  # x is the one axis the bump breaks
    assert score < 1e-6


def _run(v, f, targets, **kw):
    out, info = optimise_mesh(v, f, targets, **kw)
    check_mesh(out, f)  # watertight, manifold, outward, no self-intersections
    return out, info


def test_curvature_term_decreases_paper_step():
    s = trimesh.creation.icosphere(3, radius=10.0)
    _, info = _run(s.vertices, s.faces, OptimiseTargets(kappa=0.08), iterations=100)
    assert info["final"]["kappa"] < info["initial"]["kappa"]
    assert info["final"]["tau"] == info["final"]["sym"] == info["final"]["int"] == 0


def test_thickness_term_decreases_and_wall_thickens():
    slab = _slab(2.0)
    out, info = _run(slab.vertices, slab.faces, OptimiseTargets(tau=2.5), step=1e-3, iterations=200)
    assert info["final"]["tau"] < 0.2 * info["initial"]["tau"]
    assert 2.2 < np.ptp(out[:, 2]) <= 2.6


def test_thickness_term_decreases_at_paper_step():
    slab = _slab(2.0)
    _, info = _run(slab.vertices, slab.faces, OptimiseTargets(tau=2.5), iterations=100)
    assert info["final"]["tau"] < info["initial"]["tau"]


def test_symmetry_term_decreases():
    v, f = _bumped_sphere()
    plane = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0))
    _, paper = _run(v, f, OptimiseTargets(plane=plane), iterations=100)
    assert paper["final"]["sym"] < paper["initial"]["sym"]
    _, fast = _run(v, f, OptimiseTargets(plane=plane), step=1e-2, iterations=300)
    assert fast["final"]["sym"] < 1e-3 * fast["initial"]["sym"]
    # the reported term is lambda1 (0.5) x Formula 13 with nearest-vertex correspondence
    mirrored = reflect(v, *plane)
    raw = (cKDTree(v).query(mirrored)[0] ** 2).sum()
    assert paper["initial"]["sym"] == pytest.approx(0.5 * raw)


def test_interface_term_decreases():
    box = trimesh.creation.box((20, 20, 10))
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=2.0)
    box = trimesh.Trimesh(v, f)
    v = box.vertices.copy()
    top = v[:, 2] > 4.99
    v[top, 2] += 0.05 * v[top, 0]  # tilt the top face by ~2.9 deg
    _, info = _run(v, box.faces, OptimiseTargets(interface_normal=(0, 0, 1)), step=1e-2, iterations=200)
    assert info["interface_faces"] > 0
    assert info["final"]["int"] < 0.9 * info["initial"]["int"]
    # explicit face list behaves the same as the angle selection
    fn = trimesh.Trimesh(v, box.faces, process=False).face_normals
    idx = np.flatnonzero(fn[:, 2] > math.cos(math.radians(20)))
    _, info2 = _run(v, box.faces, OptimiseTargets(interface_normal=(0, 0, 1), interface_faces=idx),
                    step=1e-2, iterations=200)
    assert info2["final"]["int"] == pytest.approx(info["final"]["int"])


def test_all_terms_together_decrease_at_paper_step_and_mesh_stays_valid():
    s = trimesh.creation.icosphere(4)
    v = s.vertices * [10.0, 10.0, 2.5]  # smooth 5 mm thick disc
    v[:, 2] += 0.1 * v[:, 0] * (v[:, 2] / 2.5) ** 2  # breaks the z-mirror symmetry
    targets = OptimiseTargets(kappa=0.1, tau=5.5, plane=((0, 0, 0), (0, 0, 1)),
                              interface_normal=(0, 0, 1))
    _, info = _run(v, s.faces, targets, iterations=100)
    for term in ("kappa", "tau", "sym", "int", "total"):
        assert info["final"][term] < info["initial"][term], term
    assert info["backtracks"] == 0


def test_backtracking_never_returns_a_self_intersecting_mesh():
    """Sum kappa^2 folds the 2 mm side strip of a sharp slab within ~10 steps; the
    checkpoints catch it, go back to the last clean state and halve the step."""
    slab = _slab(2.0, size=20.0)
    v = slab.vertices.copy()
    v[:, 2] += 0.02 * v[:, 0] * (v[:, 2] > 0)
    out, info = _run(v, slab.faces, OptimiseTargets(kappa=0.0), step=1e-3, iterations=30,
                     check_every=10)
    assert info["backtracks"] >= 1 and info["final_step"] < 1e-3
    assert info["checks"]["self_intersections"] == 0


def test_converges_early_when_nothing_to_do():
    s = trimesh.creation.icosphere(3, radius=10.0)
    out, info = _run(s.vertices, s.faces, OptimiseTargets(plane=((0, 0, 0), (1, 0, 0))))
    assert info["converged"] and info["iterations"] < 500
    np.testing.assert_allclose(out, s.vertices, atol=1e-6)


def test_bad_targets_raise():
    s = trimesh.creation.icosphere(1)
    with pytest.raises(GeometryError, match="plane"):
        optimise_mesh(s.vertices, s.faces, OptimiseTargets(plane="mirror"))
    with pytest.raises(GeometryError, match="interface_normal"):
        optimise_mesh(s.vertices, s.faces, OptimiseTargets(interface_normal=(0, 0, 0)))
    with pytest.raises(GeometryError, match="step"):
        optimise_mesh(s.vertices, s.faces, OptimiseTargets(kappa=0.1), step=-1.0)
    with pytest.raises(GeometryError, match="kappa"):
        optimise_mesh(s.vertices, s.faces, OptimiseTargets(kappa=float("nan")))
