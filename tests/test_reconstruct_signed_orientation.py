"""Signed-graph orientation with wall-side priors: sandwich oracle, thin-walled box, solids."""

from __future__ import annotations

import numpy as np
import pytest

from paramcad.errors import PointCloudError, SpecError
from paramcad.reconstruct import _analytic as A
from paramcad.reconstruct.config import NormalConfig
from paramcad.reconstruct.normals import estimate_normals, orient_normals, pca_normals
from paramcad.reconstruct.signed_orientation import orient_normals_signed, wall_side_prior


def _sandwich(n: int = 1200, gap: float = 2.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Two 60 x 60 mm sheets at z = 0 and z = gap: outward normals -z and +z."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 60, size=(n, 2))
    z = np.where(np.arange(n) % 2 == 0, 0.0, gap)
    truth = np.zeros((n, 3))
    truth[:, 2] = np.where(z > 0, 1.0, -1.0)
    return np.column_stack([xy, z]), truth


def test_wall_side_prior_points_away_from_the_other_sheet():
    p, truth = _sandwich()
    rng = np.random.default_rng(1)
    raw = truth * rng.choice([-1.0, 1.0], size=(len(p), 1))
    u, conf = wall_side_prior(p, raw)
    oriented = raw * u[:, None]
    interior = (p[:, :2] > 8).all(axis=1) & (p[:, :2] < 52).all(axis=1)
    assert np.allclose(oriented[interior], truth[interior])
    assert (conf[interior] > 0.6).mean() >= 0.95 and np.median(conf[interior]) == 1.0


def test_wall_side_prior_is_silent_on_a_single_sheet_and_across_creases():
    rng = np.random.default_rng(2)
    flat = np.column_stack([rng.uniform(0, 60, size=(800, 2)), np.zeros(800)])
    nrm = np.tile([0.0, 0.0, 1.0], (800, 1))
    _, conf = wall_side_prior(flat, nrm)
    assert conf.max() == 0.0
    # an L of two perpendicular sheets: neighbours across the crease are not parallel
    wall = np.column_stack([np.zeros(800), rng.uniform(0, 60, 800), rng.uniform(0, 60, 800)])
    pts = np.vstack([flat, wall])
    nrm2 = np.vstack([nrm, np.tile([1.0, 0.0, 0.0], (800, 1))])
    _, conf2 = wall_side_prior(pts, nrm2)
    assert conf2.max() == 0.0


def test_sandwich_oriented_outward_where_mst_cannot_tell():
    p, truth = _sandwich()
    nrm, info = orient_normals_signed(p, np.tile([0.0, 0.0, 1.0], (len(p), 1)))
    assert info["method"] == "signed"
    assert (np.einsum("ij,ij->i", nrm, truth) > 0).mean() >= 0.97


@pytest.mark.parametrize("n, signed_min", [(2048, 0.9), (8000, 0.9)])
def test_thin_wall_box_shell_signed_beats_mst(n, signed_min):
    """2 mm walls: at 2,048 and 8,000 points MST gets about half the signs right
    (measured 0.53), the signed graph >= 0.9 (measured 0.96 and 0.94)."""
    p, truth, _ = A.box_shell(n)
    raw = pca_normals(p)
    mst, _ = orient_normals(p, raw)
    signed, info = orient_normals_signed(p, raw)
    ok = lambda x: (np.einsum("ij,ij->i", x, truth) > 0).mean()  # noqa: E731
    assert ok(mst) < 0.7
    assert ok(signed) >= signed_min
    assert info["method"] == "signed" and info["energy_signed"] < info["energy_mst"]


def _comb(n: int, gap: float, slots: int = 8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 60 x 40 x 20 mm block with ``slots`` grooves ``gap`` mm wide and 16 mm deep: points and
    outward normals. Across a groove the two parallel faces have air, not material, between."""
    import manifold3d as m3
    import trimesh

    body = m3.Manifold.cube((60.0, 40.0, 20.0))
    for i in range(slots):
        body = body - m3.Manifold.cube((gap, 50.0, 16.0)).translate((5.0 + 6.5 * i, -5.0, 4.0))
    mesh = body.to_mesh()
    tm = trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), process=False)
    p, fi = trimesh.sample.sample_surface(tm, n, seed=seed)
    return np.asarray(p), tm.face_normals[fi]


def test_grooves_mislead_the_prior_and_the_edge_weight_picks_mst():
    """1.5 mm grooves at 25,000 points: the wall-side prior reads each groove as a wall and
    points its faces inward; the signed result has 45 % of the signs right, MST 99 %. MST
    violates less edge weight (7,302 against 9,175) but more prior (6,940 against 142):
    compared with the prior in (before session 22) the signed result was returned."""
    p, truth = _comb(25_000, 1.5)
    raw = pca_normals(p)
    ok = lambda x: (np.einsum("ij,ij->i", x, truth) > 0).mean()  # noqa: E731
    alone, _ = orient_normals_signed(p, raw, compare_mst=False)
    chosen, info = orient_normals_signed(p, raw)
    assert ok(alone) < 0.6
    assert info["method"] == "mst" and ok(chosen) >= 0.98
    assert info["energy_mst"] < info["energy_signed"] and info["prior_mst"] > info["prior_signed"]


@pytest.mark.parametrize("seed", [4001, 4002, 4003])
def test_the_knobs_whose_grooves_broke_poisson_are_oriented(seed):
    """The benchmark's 25,000-point control knobs of seeds 4001-4003 (session 22: the
    signed result chosen with 49.8, 77.9 and 42.4 % of the signs right; Poisson then gave no
    closed mesh, or one far from the points). Measured now: MST, 99.7, 98.2 and 99.9 %."""
    from paramcad.benchmarks.reconstruct import GT_DEFLECTION, ground_truth_solid
    from paramcad.sampling import sample_surface, tessellate

    v, f = tessellate(ground_truth_solid("control_knob", seed), deflection=GT_DEFLECTION)
    p, truth, _ = sample_surface(v, f, 25_000, np.random.default_rng(seed))
    nrm, info = estimate_normals(p, orientation="signed")
    assert info["method"] == "mst" and (np.einsum("ij,ij->i", nrm, truth) > 0).mean() >= 0.98


def test_solids_keep_every_normal_outward():
    for p, truth in (A.sphere(2048)[:2], A.torus(2048)[:2]):
        nrm, info = estimate_normals(p, orientation="signed")
        assert (np.einsum("ij,ij->i", nrm, truth) > 0).all()


def test_result_does_not_depend_on_input_signs():
    p, truth, _ = A.box_shell(2048)
    raw = pca_normals(p)
    flips = np.random.default_rng(4).choice([-1.0, 1.0], size=(len(p), 1))
    a, _ = orient_normals_signed(p, raw)
    b, _ = orient_normals_signed(p, raw * flips)
    assert (np.einsum("ij,ij->i", a, b) > 0).mean() >= 0.99


def test_bad_inputs_raise():
    p, n, _ = A.sphere(200)
    with pytest.raises(PointCloudError, match="normals"):
        orient_normals_signed(p, n[:50])
    bad = n.copy()
    bad[3] = np.nan
    with pytest.raises(PointCloudError, match="normals"):
        orient_normals_signed(p, bad)
    with pytest.raises(PointCloudError, match="orientation"):
        estimate_normals(p, orientation="random")
    with pytest.raises(SpecError, match="orientation"):
        NormalConfig(orientation="hoppe")
    with pytest.raises(SpecError, match="mst_margin"):
        NormalConfig(mst_margin=1.0)


def test_mst_margin_reaches_the_choice():
    """On the sandwich with PCA normals the signed graph violates 503 of MST's 3,879 edge
    weight (13 %): taken at the default 4 % margin, not when it must beat MST by 99.9 %."""
    p, truth = _sandwich()
    default, info = estimate_normals(p)
    strict, strict_info = estimate_normals(p, mst_margin=NormalConfig(mst_margin=0.999).mst_margin)
    assert info["method"] == "signed" and strict_info["method"] == "mst"
    assert info["energy_signed"] < 0.2 * info["energy_mst"]


@pytest.mark.parametrize("family, seed", [("hub_cap", 4000), ("radome", 4007)])
def test_thin_domes_at_2048_points_get_their_signs(family, seed):
    """Regression (session 5): with the point spacing above the wall (2,048 points on a
    ~190 mm dome with 2 mm walls) the wall-side votes used to need offsets above the wall
    itself, and half the signs came out wrong (0.51 and 0.60 right on these two benchmark
    parts, which then failed the mesh checks). Now 0.88 and 0.92."""
    from paramcad.benchmarks.reconstruct import GT_DEFLECTION, ground_truth_solid
    from paramcad.sampling import sample_surface, tessellate

    v, f = tessellate(ground_truth_solid(family, seed), deflection=GT_DEFLECTION)
    p, truth, _ = sample_surface(v, f, 2048, np.random.default_rng(seed))
    est, _ = estimate_normals(p)
    assert np.mean(np.einsum("ij,ij->i", est, truth) > 0) > 0.8
