"""reconstruct_mesh end to end: validation, report, watertight results, the thin-wall case."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from paramcad.errors import GeometryError, PointCloudError
from paramcad.reconstruct import (
    CheckConfig,
    DensifyConfig,
    MeshResult,
    NormalConfig,
    OptimiseConfig,
    OptimiseTargets,
    ReconstructConfig,
    check_mesh,
    reconstruct_mesh,
)
from paramcad.metrics import point_to_surface
from paramcad.reconstruct import _analytic as A

STAGES = ("outliers", "normals", "densify", "poisson", "smoothing", "optimise", "checks", "total")


def test_sphere_2048_watertight_outward_close_to_truth():
    p, _, dist = A.sphere(2048)
    res = reconstruct_mesh(p)
    assert isinstance(res, MeshResult)
    rep = res.report
    assert rep["checks"]["failed"] == [] and rep["checks"]["manifold3d"] == "NoError"
    assert rep["checks"]["volume"] == pytest.approx(4 / 3 * np.pi * 40**3, rel=0.01)
    assert dist(res.vertices).mean() < 0.1 and dist(res.vertices).max() < 0.5
    assert set(STAGES) <= set(rep["seconds"]) and all(t >= 0 for t in rep["seconds"].values())
    assert rep["n_input"] == rep["n_kept"] == 2048 and rep["optimise"] == "skipped"
    assert rep["n_vertices"] == len(res.vertices) and rep["n_faces"] == len(res.faces)
    check_mesh(res.vertices, res.faces)  # independent re-check of the returned arrays


def test_despike_is_opt_in_and_keeps_the_mesh_closed():
    from paramcad.errors import SpecError
    from paramcad.reconstruct import SmoothingConfig

    p, _, dist = A.sphere(500)
    assert "despike" not in reconstruct_mesh(p).report["smoothing"]  # off by default
    res = reconstruct_mesh(p, ReconstructConfig(smoothing=SmoothingConfig(despike_deg=35.0)))
    info = res.report["smoothing"]["despike"]
    assert info["kinks_after"] <= info["kinks_before"] and info["steps"] <= 8
    assert res.report["checks"]["failed"] == [] and dist(res.vertices).mean() < 0.2
    with pytest.raises(SpecError, match="despike_deg"):
        SmoothingConfig(despike_deg=-1.0)


def test_result_is_frozen_and_read_only():
    p, _, _ = A.sphere(500)
    res = reconstruct_mesh(p)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.vertices = np.zeros((1, 3))  # type: ignore[misc]
    with pytest.raises(ValueError):
        res.vertices[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        ReconstructConfig().poisson.depth = 8  # type: ignore[misc]


def test_paper_defaults_live_in_the_config():
    c = ReconstructConfig()
    assert (c.poisson.depth, c.poisson.point_weight) == (12, 0.001)
    assert c.smoothing.lamb == 0.3  # its iterations are ours: 100 Taubin steps (paper: 20 Laplacian)
    assert c.outliers.n_sigma == 2.0
    o = c.optimise
    got = (o.alpha, o.beta, o.lambda_sym, o.lambda_int, o.step, o.iterations)
    assert got == (0.6, 0.4, 0.5, 0.3, 1e-4, 500)


def test_torus_with_planted_outliers_and_noise():
    p, _, dist = A.torus(2048)
    rng = np.random.default_rng(4)
    p = p + 0.1 * rng.normal(size=p.shape)
    out = rng.uniform(p.min(0) - 10, p.max(0) + 10, (60, 3))
    res = reconstruct_mesh(np.vstack([p, out]))
    assert res.report["n_outliers"] >= 30
    assert res.report["checks"]["failed"] == []
    assert res.report["checks"]["volume"] == pytest.approx(2 * np.pi**2 * 40 * 12**2, rel=0.02)
    assert np.median(dist(res.vertices)) < 0.2


def test_optimisation_runs_when_targets_are_given():
    p, _, _ = A.sphere(1000)
    cfg = ReconstructConfig(optimise=OptimiseConfig(iterations=30))
    res = reconstruct_mesh(p, cfg, OptimiseTargets(kappa=0.02, plane="detect"))
    opt = res.report["optimise"]
    assert opt["iterations"] == 30 and opt["backtracks"] == 0
    assert opt["final"]["total"] < opt["initial"]["total"]
    assert res.report["checks"]["failed"] == []


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_thin_wall_shell_2048_is_reconstructed_with_the_wall_side_normals(seed):
    """The hard case: 2 mm walls at 2,048 points (spacing ~3.7 mm). MST normals
    get about half the signs wrong and Poisson returns an open surface or a
    +1,000 % blob, which the checks reject (pinned below). The default signed
    orientation (wall-side priors) plus the tangent-disc densification give a
    closed mesh within ~0.3 mm of the surface (both ways), +7-9 % volume, and
    some holes through the undersampled walls (Euler characteristic -62 to -74
    measured; documented in docs/reconstruct.md). Without densification: ~0.7 mm
    and +26-33 % volume (pinned on seed 0)."""
    p, _, dist = A.box_shell(2048, seed=seed)
    rng = np.random.default_rng(100 + seed)
    p = np.vstack([p, rng.uniform(p.min(0) - 10, p.max(0) + 10, (41, 3))])
    truth = A.box_shell(20_000, seed=99)[0]
    true_volume = 120 * 60 * 20 - 116 * 56 * 18
    res = reconstruct_mesh(p)
    assert not res.report["checks"]["failed"] and res.report["normals"]["orientation"] == "signed"
    assert res.report["n_poisson_input"] == 8 * res.report["n_kept"]
    assert dist(res.vertices).mean() < 0.4
    assert point_to_surface(truth, res.vertices, res.faces).mean() < 0.45  # the walls are there
    assert 1.0 < res.report["checks"]["volume"] / true_volume < 1.15
    assert res.report["checks"]["euler"] < 2  # handles through the walls: the known limit at this density
    if seed == 0:
        sparse = reconstruct_mesh(p, ReconstructConfig(densify=DensifyConfig(enabled=False)))
        assert dist(sparse.vertices).mean() > 0.6
        assert point_to_surface(truth, sparse.vertices, sparse.faces).mean() > 0.7
        assert sparse.report["checks"]["volume"] / true_volume > 1.2
    mst = ReconstructConfig(normals=NormalConfig(orientation="mst"))
    with pytest.raises(GeometryError, match=r"reconstructed mesh: check '(watertight|fidelity|manifold3d)' failed"):
        reconstruct_mesh(p, mst)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.zeros((0, 3)), "empty"),
        (np.full((500, 3), np.inf), "non-finite"),
        (np.zeros((500, 2)), "shape"),
        (np.zeros((50, 3)), "at least 100"),
        ([[0, 0]], "shape"),
    ],
)
def test_bad_clouds_raise_point_cloud_error(bad, match):
    with pytest.raises(PointCloudError, match=match) as err:
        reconstruct_mesh(bad)
    assert str(err.value).startswith("points")


def test_bad_min_points_setting():
    p, _, _ = A.sphere(200)
    with pytest.raises(PointCloudError, match="min_points"):
        reconstruct_mesh(p, ReconstructConfig(min_points=5))


def test_import_is_light():
    code = ("import sys, paramcad.reconstruct as r; "
            "print(any(m in sys.modules for m in ('torch', 'lagrange', 'build123d')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.slow
@pytest.mark.parametrize("shape", ["sphere", "torus", "shell"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_clouds_25000_watertight(shape, seed):
    gen = {"sphere": A.sphere, "torus": A.torus, "shell": A.box_shell}[shape]
    p, _, dist = gen(25_000, seed=seed)
    res = reconstruct_mesh(p)
    assert res.report["checks"]["failed"] == []
    limit = {"sphere": 0.03, "torus": 0.03, "shell": 0.2}[shape]
    assert dist(res.vertices).mean() < limit


def test_snapping_puts_a_box_cloud_s_faces_back_on_their_planes():
    """A 40 x 30 x 20 mm box sampled at 8,000 points. In the pipeline, snapping finds the six
    planes and the mesh still passes every check. On the plain Poisson mesh, the vertices it
    snaps inside each face lie on one plane, where Poisson put the face (not off it)."""
    import trimesh

    from paramcad.reconstruct import SnapConfig, snap_to_primitives
    from paramcad.sampling import sample_surface

    box = trimesh.creation.box(extents=(40.0, 30.0, 20.0))
    half = np.array([20.0, 15.0, 10.0])
    pts, _, _ = sample_surface(np.asarray(box.vertices, float), np.asarray(box.faces, np.int64), 8000,
                               np.random.default_rng(0))
    snapped = reconstruct_mesh(pts, ReconstructConfig(snap=SnapConfig(enabled=True)))
    info = snapped.report["snap"]
    assert info["primitives"] == ["plane"] * 6 and 0.3 < info["snapped"] and info["max_move"] <= 0.2
    assert snapped.report["checks"]["failed"] == []
    assert snapped.report["checks"]["volume"] == pytest.approx(24_000.0, rel=0.01)

    plain = reconstruct_mesh(pts)
    assert plain.report["snap"] == "skipped"
    v = plain.vertices
    out, _ = snap_to_primitives(v, plain.faces, distance=0.2)
    moved = np.linalg.norm(out - v, axis=1) > 0
    gap = np.abs(np.abs(v) - half)
    inside = np.sort(gap, axis=1)[:, 1] > 3.0
    axis = np.argmin(gap, axis=1)
    for ax in range(3):
        for sign in (-1, 1):
            face = inside & (axis == ax) & (np.sign(v[:, ax]) == sign)
            on = face & moved
            assert on.sum() > 0.5 * face.sum()
            q = out[on]
            assert np.linalg.svd(q - q.mean(axis=0), compute_uv=False)[-1] / np.sqrt(len(q)) < 1e-9
            assert abs(np.median(out[face, ax]) - np.median(v[face, ax])) < 0.01


def _sphere_cloud(n=3000, r=30.0, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return r * d


def _torn_poisson(calls):
    """screened_poisson stand-in: at the paper's weight the sphere with its top cap cut flat at
    z = 18 mm (the cap's points, up to 12 mm away, are then far from the mesh), at any other
    weight the whole sphere."""
    import trimesh

    def fake(points, normals, depth=12, point_weight=0.001, samples_per_node=1.5):
        calls.append(point_weight)
        s = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
        v, f = np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)
        if point_weight == 0.001:
            v[:, 2] = np.minimum(v[:, 2], 18.0)
        return v, f
    return fake


def test_a_torn_thin_wall_is_meshed_again_with_stronger_screening(monkeypatch):
    import paramcad.reconstruct as rc
    from paramcad.reconstruct import ReconstructConfig, reconstruct_mesh
    from paramcad.reconstruct.config import PoissonConfig

    calls: list[float] = []
    monkeypatch.setattr(rc, "screened_poisson", _torn_poisson(calls))
    pts = _sphere_cloud()
    m = reconstruct_mesh(pts, ReconstructConfig(poisson=PoissonConfig(retry_point_weight=1.0)))
    assert calls == [0.001, 1.0]
    assert m.report["retry"]["kept"] == "retry" and m.report["retry"]["point_weight"] == 1.0
    assert "coverage" in m.report["retry"]["first"]["failed"] and m.report["retry"]["first"]["coverage_far_share"] > 0.05
    assert not m.report["checks"]["failed"]
    # the default retry is the finer octree alone, and it tears here too (this stand-in tears at
    # the paper's weight whatever the octree): the first mesh stays, and so does the error
    calls.clear()
    with pytest.raises(GeometryError, match="coverage"):
        reconstruct_mesh(pts)
    assert calls == [0.001, 0.001]
    # without any retry the tear is the error at once
    calls.clear()
    with pytest.raises(GeometryError, match="coverage"):
        reconstruct_mesh(pts, ReconstructConfig(poisson=PoissonConfig(retry_samples_per_node=None)))
    assert calls == [0.001]


def test_a_retry_with_a_sheet_fails_support_and_the_first_error_stands(monkeypatch):
    """The default finer-octree retry closes the tear but adds a sheet (a second sphere 4 mm
    inside, ~4 point spacings: fidelity passes it, support does not): the retry is not kept."""
    import trimesh

    import paramcad.reconstruct as rc
    from paramcad.reconstruct import CheckConfig, ReconstructConfig, reconstruct_mesh

    def fake(points, normals, depth=12, point_weight=0.001, samples_per_node=1.5):
        s = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
        v, f = np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)
        if samples_per_node == 1.5:  # torn at the default octree
            v[:, 2] = np.minimum(v[:, 2], 18.0)
            return v, f
        inner = trimesh.creation.icosphere(subdivisions=4, radius=26.0)  # the retry's sheet (a cavity)
        return np.vstack([v, inner.vertices]), np.vstack([f, inner.faces[:, ::-1] + len(v)])

    monkeypatch.setattr(rc, "screened_poisson", fake)
    monkeypatch.setattr(rc, "largest_component", lambda v, f: (v, f, {"components": 1}))
    cfg = ReconstructConfig(checks=CheckConfig(raise_on_failure=False))
    m = reconstruct_mesh(_sphere_cloud(), cfg)
    r = m.report["retry"]
    assert r["kept"] == "first" and r["failed"] == ["support"] and r["samples_per_node"] == 1.0
    assert "coverage" in m.report["checks"]["failed"]  # the first (torn) mesh's failures stand
    with pytest.raises(GeometryError, match="coverage"):
        reconstruct_mesh(_sphere_cloud())


def test_a_retry_that_fails_too_keeps_the_first_mesh_and_says_so(monkeypatch):
    import paramcad.reconstruct as rc
    from paramcad.reconstruct import ReconstructConfig, reconstruct_mesh
    from paramcad.reconstruct.config import CheckConfig, PoissonConfig

    calls: list[float] = []
    tear = _torn_poisson([])
    monkeypatch.setattr(rc, "screened_poisson", lambda p, n, depth, point_weight, spn: (
        calls.append(point_weight), tear(p, n, depth, 0.001, spn))[1])  # tears at every weight
    cfg = ReconstructConfig(poisson=PoissonConfig(retry_point_weight=4.0), checks=CheckConfig(raise_on_failure=False))
    m = reconstruct_mesh(_sphere_cloud(), cfg)
    assert calls == [0.001, 4.0] and m.report["retry"]["kept"] == "first"
    assert "coverage" in m.report["retry"]["failed"] and "coverage" in m.report["checks"]["failed"]


def test_a_torn_thin_wall_is_meshed_again_on_a_finer_octree(monkeypatch):
    """retry_samples_per_node (1.0 by default): the retry runs at that samples-per-node (the weight unchanged)."""
    import trimesh

    import paramcad.reconstruct as rc
    from paramcad.reconstruct import ReconstructConfig, reconstruct_mesh
    from paramcad.reconstruct.config import PoissonConfig

    calls: list[tuple[float, float]] = []

    def fake(points, normals, depth=12, point_weight=0.001, samples_per_node=1.5):
        calls.append((point_weight, samples_per_node))
        s = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
        v, f = np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)
        if samples_per_node == 1.5:  # torn at the default octree
            v[:, 2] = np.minimum(v[:, 2], 18.0)
        return v, f

    monkeypatch.setattr(rc, "screened_poisson", fake)
    m = reconstruct_mesh(_sphere_cloud())  # the default retry
    assert calls == [(0.001, 1.5), (0.001, 1.0)]
    r = m.report["retry"]
    assert r["kept"] == "retry" and r["samples_per_node"] == 1.0 and "point_weight" not in r
    assert r["first"]["samples_per_node"] == 1.5 and "coverage" in r["first"]["failed"]
    assert not m.report["checks"]["failed"]
    # a retry setting equal to the first run's is no retry: the tear is the error
    calls.clear()
    with pytest.raises(GeometryError, match="coverage"):
        reconstruct_mesh(_sphere_cloud(), ReconstructConfig(poisson=PoissonConfig(retry_samples_per_node=1.5)))
    assert calls == [(0.001, 1.5)]
