"""Normals: PCA against a slow reference, sphere oracle, MST consistency, outward sign."""

from __future__ import annotations

import numpy as np
import pytest

from paramcad.errors import PointCloudError
from paramcad.reconstruct import _analytic as A
from paramcad.reconstruct.normals import (
    estimate_normals,
    orient_normals,
    outward_score,
    pca_normals,
)


def _slow_pca(x, k):
    out = []
    for i in range(len(x)):
        nb = x[np.argsort(np.linalg.norm(x - x[i], axis=1))[: k + 1]]
        _, s, vt = np.linalg.svd(nb - nb.mean(0))
        out.append((vt[-1], s[-1] ** 2 / (s**2).sum()))
    return out


def test_pca_matches_slow_reference_single_and_multi_scale():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(80, 3)) * [10, 5, 0.5]
    one = pca_normals(x, k=7)
    ref7 = _slow_pca(x, 7)
    assert np.allclose(np.abs(np.einsum("ij,ij->i", one, [r[0] for r in ref7])), 1, atol=1e-8)
    multi = pca_normals(x, k=(5, 9))
    ref5, ref9 = _slow_pca(x, 5), _slow_pca(x, 9)
    want = [a[0] if a[1] <= b[1] else b[0] for a, b in zip(ref5, ref9)]
    assert np.allclose(np.abs(np.einsum("ij,ij->i", multi, want)), 1, atol=1e-8)


@pytest.mark.parametrize("n, noise", [(2048, 0.0), (2048, 0.2), (25_000, 0.1)])
def test_sphere_oracle_normals_are_the_points(n, noise):
    p, _, _ = A.sphere(n, radius=40.0)
    truth = p / 40.0
    p = p + noise * np.random.default_rng(3).normal(size=p.shape)
    nrm, info = estimate_normals(p)
    dots = np.einsum("ij,ij->i", nrm, truth)
    assert (dots > 0).all(), "every sphere normal must point outward"
    assert (dots > 0.98).mean() >= 0.99
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1)
    assert info["components"] == 1


def test_torus_normals_agree_with_truth():
    p, truth, _ = A.torus(2048)
    nrm, _ = estimate_normals(p)
    dots = np.einsum("ij,ij->i", nrm, truth)
    assert (dots > 0).all()
    assert (dots > 0.95).mean() >= 0.99


def test_orientation_is_independent_of_input_signs():
    p, truth, _ = A.torus(2048)
    rng = np.random.default_rng(5)
    signs = rng.choice([-1.0, 1.0], size=len(p))[:, None]
    a, _ = orient_normals(p, truth * signs)
    assert np.allclose(a, truth)
    b, info = orient_normals(p, -truth)  # all inward: one component flipped back out
    assert np.allclose(b, truth) and info["flipped_components"] == 1
    assert all(s > 0 for s in info["scores"])


def test_outward_score_is_three_volume_over_area_on_sphere():
    p, truth, _ = A.sphere(25_000, radius=40.0)
    # 3 V / A = R for a sphere
    assert outward_score(p, truth) == pytest.approx(40.0, rel=0.02)
    assert outward_score(p, -truth) == pytest.approx(-40.0, rel=0.02)


def test_two_separate_spheres_each_oriented_outward():
    p1, n1, _ = A.sphere(1500, radius=10.0, seed=1)
    p2, n2, _ = A.sphere(1500, radius=10.0, seed=2)
    p = np.vstack([p1, p2 + [50.0, 0, 0]])
    truth = np.vstack([n1, n2])
    nrm, info = estimate_normals(p)
    assert info["components"] == 2
    assert (np.einsum("ij,ij->i", nrm, truth) > 0).all()


def test_thin_wall_shell_dense_tilt_term_keeps_walls_apart():
    """2 mm walls at 25,000 points (spacing ~1 mm): Hoppe's weight alone lets the
    tree jump between the two sides (~50 % right); the edge-tilt term fixes it."""
    p, truth, _ = A.box_shell(25_000)
    raw = pca_normals(p)
    ours, _ = orient_normals(p, raw, gamma=1.0)
    hoppe, _ = orient_normals(p, raw, gamma=0.0)
    ok_ours = (np.einsum("ij,ij->i", ours, truth) > 0).mean()
    ok_hoppe = (np.einsum("ij,ij->i", hoppe, truth) > 0).mean()
    assert ok_ours >= 0.98
    assert ok_hoppe < 0.8


def test_thin_wall_shell_sparse_is_the_known_hard_case_for_mst():
    """At 2,048 points the spacing (~3.7 mm) exceeds the 2 mm wall: MST alone
    cannot tell the two sides apart and about half of the signs are wrong. Pinned
    so that a change is noticed; the default orientation ("signed", wall-side
    priors) gets >= 90 % (tests/test_reconstruct_signed_orientation.py)."""
    p, truth, _ = A.box_shell(2048)
    nrm, _ = estimate_normals(p, orientation="mst")
    ok = (np.einsum("ij,ij->i", nrm, truth) > 0).mean()
    assert 0.4 < ok < 0.7
    default, info = estimate_normals(p)
    assert info["method"] == "signed"
    assert (np.einsum("ij,ij->i", default, truth) > 0).mean() >= 0.9


def test_bad_inputs_raise():
    p, n, _ = A.sphere(100)
    with pytest.raises(PointCloudError, match="normals"):
        orient_normals(p, n[:50])
    with pytest.raises(PointCloudError, match="k"):
        pca_normals(p, k=1)
    with pytest.raises(PointCloudError, match="points"):
        pca_normals(p[:10], k=16)
