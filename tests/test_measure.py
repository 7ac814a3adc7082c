"""Tests of paramcad.measure: analytic oracles, cross-representation agreement,
gradients, invariances and input validation.

Default run ~30 s on one core. Longer checks are marked ``slow`` (``make test-slow``).

Tolerances of the cloud-vs-B-Rep checks come from docs/parameters.md
("Agreement on the oracle shapes": 8 shapes x 5 seeds at 2,048 points); each is
about 1.5-2 x the largest error measured there.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
import torch

from paramcad.errors import GeometryError, PointCloudError
from paramcad.measure import (
    DEFAULT_MEASURE_CONFIG,
    MeasureConfig,
    Measurement,
    measure_cloud,
    measure_mesh,
    measure_points,
    measure_solid,
)
from paramcad.measure.mesh import (
    closest_point_on_triangles,
    principal_frame,
    shrinking_ball,
    surface_moments,
    weighted_percentile,
)
from paramcad.sampling import sample_surface, tessellate
from paramcad.spec.params import PARAMETER_NAMES

bd = pytest.importorskip("build123d")

slow = pytest.mark.slow

@pytest.fixture(autouse=True, scope="module")
def _one_torch_thread():
    # measure_cloud runs many small batched ops: on a shared 2-core machine two
    # intra-op threads were 5-15x slower than one
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# cloud vs B-Rep at 2,048 uniform points (see module docstring)
CLOUD_TOL = {
    "length": ("rel", 0.025),
    "curvature": ("abs", 0.006),
    "thickness": ("rel", 0.03),
    "symmetry": ("abs", 0.05),
    "volume": ("rel", 0.15),
    "local_thickness": ("rel", 0.08),
}
# mesh (fine tessellation, 0.05 mm) vs B-Rep
MESH_TOL = {
    "length": ("rel", 1e-3),
    "curvature": ("abs", 3e-3),
    "thickness": ("abs", 0.02),
    "symmetry": ("abs", 0.01),
    "volume": ("rel", 5e-3),
    "local_thickness": ("abs", 0.03),
}


def _close(name: str, got: float, want: float, tol: dict) -> None:
    kind, t = tol[name]
    err = abs(got - want) if kind == "abs" else abs(got - want) / max(abs(want), 1e-12)
    assert err <= t, f"{name}: got {got:.6g}, want {want:.6g} ({kind} error {err:.3g} > {t})"


# ---------------------------------------------------------------------------
# oracle shapes (closed form answers)
# ---------------------------------------------------------------------------

R_TUBE, r_TUBE, L_TUBE = 20.0, 17.0, 100.0
R_SPH, r_SPH = 30.0, 27.0


def _plate():
    return bd.Box(200, 50, 4)


def _tube():
    return bd.Cylinder(R_TUBE, L_TUBE) - bd.Cylinder(r_TUBE, L_TUBE)


def _sphere_shell():
    return bd.Sphere(R_SPH) - bd.Sphere(r_SPH)


def _asym():
    # plate with an off-centre boss: no exact mirror plane
    return bd.Box(100, 60, 3) + bd.Pos(30, 10, 10) * bd.Box(10, 10, 20)


SHAPES = {"plate": _plate, "tube": _tube, "sphere": _sphere_shell, "asym": _asym}


@pytest.fixture(scope="module")
def solids() -> dict:
    return {k: f() for k, f in SHAPES.items()}


@pytest.fixture(scope="module")
def brep(solids) -> dict[str, Measurement]:
    return {k: measure_solid(s) for k, s in solids.items()}


@pytest.fixture(scope="module")
def meshes(solids) -> dict:
    return {k: tessellate(s) for k, s in solids.items()}


def test_plate_oracle(brep):
    m = brep["plate"]
    assert m.length == pytest.approx(200.0, abs=1e-6)
    np.testing.assert_allclose(m.extents, [200.0, 50.0, 4.0], atol=1e-6)
    assert m.curvature == pytest.approx(0.0, abs=1e-9)  # planar faces; edges are measure zero
    assert m.thickness == pytest.approx(4.0, abs=0.01)
    assert m.local_thickness == pytest.approx(4.0, abs=0.01)
    assert m.volume == pytest.approx(40.0, rel=1e-9)
    assert m.area == pytest.approx(2 * (200 * 50 + 200 * 4 + 50 * 4), rel=1e-9)
    assert m.symmetry > 0.99
    np.testing.assert_allclose(m.axes @ m.axes.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(np.abs(m.axes[0]), [1, 0, 0], atol=1e-9)


def test_tube_oracle(brep):
    m = brep["tube"]
    a_out, a_in = 2 * math.pi * R_TUBE * L_TUBE, 2 * math.pi * r_TUBE * L_TUBE
    a_ends = 2 * math.pi * (R_TUBE**2 - r_TUBE**2)
    curv = (a_out / R_TUBE + a_in / r_TUBE) / (a_out + a_in + a_ends)  # area-weighted 1/R
    assert m.curvature == pytest.approx(curv, rel=2e-3)
    assert m.length == pytest.approx(L_TUBE, abs=1e-6)
    assert m.thickness == pytest.approx(R_TUBE - r_TUBE, abs=0.02)
    assert m.local_thickness == pytest.approx(R_TUBE - r_TUBE, abs=0.03)
    assert m.volume == pytest.approx(math.pi * (R_TUBE**2 - r_TUBE**2) * L_TUBE / 1000, rel=1e-6)
    assert m.symmetry > 0.99


def test_sphere_shell_oracle(brep):
    m = brep["sphere"]
    curv = (R_SPH + r_SPH) / (R_SPH**2 + r_SPH**2)  # (4 pi R^2 / R + 4 pi r^2 / r) / area
    assert m.curvature == pytest.approx(curv, rel=2e-3)
    assert m.length == pytest.approx(2 * R_SPH, abs=1e-6)
    assert m.thickness == pytest.approx(R_SPH - r_SPH, abs=0.02)
    assert m.volume == pytest.approx(4 / 3 * math.pi * (R_SPH**3 - r_SPH**3) / 1000, rel=1e-6)
    assert m.symmetry > 0.99


def test_asymmetric_part_is_less_symmetric(brep):
    m = brep["asym"]
    # boss area 900 of 13,700 mm^2 (6.6 %): it and its mirror image score ~0
    assert 0.80 < m.symmetry < 0.97
    assert m.thickness == pytest.approx(3.0, abs=0.01)
    # boss z in [0, 20] overlaps the plate z in [-1.5, 1.5] by 1.5 mm
    assert m.volume == pytest.approx((100 * 60 * 3 + 10 * 10 * 18.5) / 1000, rel=1e-9)


def test_measurement_api(brep):
    m = brep["plate"]
    assert list(m.as_dict()) == list(PARAMETER_NAMES)
    arr = m.to_array()
    assert arr.shape == (6,) and arr.dtype == np.float64
    assert arr[PARAMETER_NAMES.index("volume")] == m.volume
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.length = 1.0  # type: ignore[misc]
    assert not m.axes.flags.writeable
    assert isinstance(DEFAULT_MEASURE_CONFIG, MeasureConfig)
    with pytest.raises(dataclasses.FrozenInstanceError):
        DEFAULT_MEASURE_CONFIG.seed = 1  # type: ignore[misc]


def test_brep_is_deterministic(solids, brep):
    again = measure_solid(solids["asym"])
    np.testing.assert_array_equal(again.to_array(), brep["asym"].to_array())


# ---------------------------------------------------------------------------
# cross-representation agreement
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(SHAPES))
def test_mesh_agrees_with_brep(name, brep, meshes):
    v, f = meshes[name]
    mm = measure_mesh(v, f)
    for p in PARAMETER_NAMES:
        _close(p, getattr(mm, p), getattr(brep[name], p), MESH_TOL)


@pytest.mark.parametrize("name", list(SHAPES))
def test_cloud_agrees_with_brep(name, brep, meshes):
    v, f = meshes[name]
    pts, _, _ = sample_surface(v, f, 2048, np.random.default_rng(7))
    got = measure_cloud(torch.tensor(pts)).numpy()
    for k, p in enumerate(PARAMETER_NAMES):
        _close(p, float(got[k]), getattr(brep[name], p), CLOUD_TOL)


def test_measure_points_matches_measure_cloud(meshes):
    v, f = meshes["tube"]
    pts, _, _ = sample_surface(v, f, 2048, np.random.default_rng(3))
    m = measure_points(pts)
    np.testing.assert_allclose(m.to_array(), measure_cloud(torch.tensor(pts)).numpy(), rtol=1e-12)
    np.testing.assert_allclose(np.abs(m.axes[0]), [0, 0, 1], atol=0.05)
    assert m.area == pytest.approx(2 * math.pi * (R_TUBE + r_TUBE) * L_TUBE, rel=0.1)


def test_cloud_float32_and_batch(meshes):
    v, f = meshes["plate"]
    rng = np.random.default_rng(5)
    a = sample_surface(v, f, 1024, rng)[0]
    b = sample_surface(v, f, 1024, rng)[0]
    batch = torch.tensor(np.stack([a, b]), dtype=torch.float32)
    out = measure_cloud(batch)
    assert out.shape == (2, 6) and out.dtype == torch.float32
    single = measure_cloud(torch.tensor(a))
    np.testing.assert_allclose(out[0].numpy(), single.numpy(), rtol=1e-4, atol=1e-5)


def test_cloud_normals_volume(meshes):
    v, f = meshes["plate"]
    pts, nrm, _ = sample_surface(v, f, 2048, np.random.default_rng(11))
    m = measure_points(pts, normals=nrm)
    assert m.volume == pytest.approx(40.0, rel=0.15)


# ---------------------------------------------------------------------------
# gradients and invariances
# ---------------------------------------------------------------------------


def _small_cloud(n: int = 96, seed: int = 0) -> np.ndarray:
    import trimesh

    box = trimesh.creation.box((30.0, 16.0, 3.0))
    rng = np.random.default_rng(seed)
    pts, _, _ = sample_surface(np.asarray(box.vertices), np.asarray(box.faces), n, rng)
    return pts + 0.05 * rng.standard_normal(pts.shape)


_EXACT = MeasureConfig(
    cloud_straight_through=False, cloud_min_points=32, cloud_k_fit=24, cloud_refine_points=96, symmetry_refine_iters=2
)


def test_cloud_directional_derivatives_match_finite_differences():
    x = torch.tensor(_small_cloud(), requires_grad=True)
    out = measure_cloud(x, _EXACT)
    jac = torch.stack([torch.autograd.grad(out[i], x, retain_graph=True)[0] for i in range(6)])
    rng = np.random.default_rng(1)
    for _ in range(2):
        d = torch.tensor(rng.standard_normal(x.shape))
        eps = 1e-6
        with torch.no_grad():
            fd = (measure_cloud(x + eps * d, _EXACT) - measure_cloud(x - eps * d, _EXACT)) / (2 * eps)
        an = (jac * d).sum(dim=(1, 2))
        np.testing.assert_allclose(an.numpy(), fd.numpy(), rtol=1e-4, atol=1e-7)


def test_cloud_gradcheck_fast_mode():
    x = torch.tensor(_small_cloud(seed=2), requires_grad=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert torch.autograd.gradcheck(
            lambda y: measure_cloud(y, _EXACT), (x,), eps=1e-6, atol=1e-5, rtol=1e-3, fast_mode=True
        )


def test_cloud_gradients_finite_default_config(meshes):
    v, f = meshes["tube"]
    pts, _, _ = sample_surface(v, f, 2048, np.random.default_rng(2))
    x = torch.tensor(pts, dtype=torch.float32, requires_grad=True)
    target = torch.tensor([90.0, 0.05, 2.5, 0.95, 30.0, 2.8])
    loss = (((measure_cloud(x) - target) / target) ** 2).sum()
    loss.backward()
    g = x.grad
    assert g is not None and torch.isfinite(g).all()
    assert float(g.abs().max()) > 0


def test_cloud_gradient_step_reduces_loss(meshes):
    # the straight-through gradient is a descent direction of the loss
    v, f = meshes["plate"]
    pts, _, _ = sample_surface(v, f, 2048, np.random.default_rng(4))
    target = torch.tensor([180.0, 0.02, 3.5, 1.0, 35.0, 3.5], dtype=torch.float64)
    scale = torch.tensor([1 / 500, 100, 1 / 10, 1, 1 / 300, 1 / 10], dtype=torch.float64)

    def loss_of(y: torch.Tensor) -> torch.Tensor:
        return (((measure_cloud(y) - target) * scale) ** 2).sum()

    x = torch.tensor(pts, requires_grad=True)
    loss = loss_of(x)
    (g,) = torch.autograd.grad(loss, x)
    step = 0.01 / float(g.abs().max())  # moves no point by more than 0.01 mm
    with torch.no_grad():
        assert float(loss_of(x - step * g)) < float(loss)


def test_cloud_rigid_motion_and_permutation_invariance(meshes):
    from scipy.spatial.transform import Rotation

    v, f = meshes["plate"]
    pts, _, _ = sample_surface(v, f, 2048, np.random.default_rng(9))
    base = measure_cloud(torch.tensor(pts)).numpy()
    rot = Rotation.random(random_state=4).as_matrix()
    moved = measure_cloud(torch.tensor(pts @ rot.T + np.array([13.0, -70.0, 5.0]))).numpy()
    np.testing.assert_allclose(moved, base, rtol=1e-6, atol=1e-9)
    perm = np.random.default_rng(0).permutation(len(pts))
    np.testing.assert_allclose(measure_cloud(torch.tensor(pts[perm])).numpy(), base, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------------------
# kernels against slow references
# ---------------------------------------------------------------------------


def test_closest_point_on_triangles_matches_brute_force():
    rng = np.random.default_rng(0)
    tri = rng.normal(size=(200, 3, 3))
    p = rng.normal(size=(200, 3)) * 2
    fast = closest_point_on_triangles(tri, p)
    # reference: dense barycentric grid
    n = 120
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    ok = i + j <= n
    u, w = (i[ok] / n), (j[ok] / n)
    for k in range(len(p)):
        a, b, c = tri[k]
        grid = a + u[:, None] * (b - a) + w[:, None] * (c - a)
        dref = np.linalg.norm(grid - p[k], axis=1).min()
        dfast = np.linalg.norm(fast[k] - p[k])
        assert dfast <= dref + 1e-9
        assert dfast >= dref - 0.02 * np.linalg.norm(b - a + c - a)  # grid resolution


def test_surface_moments_match_monte_carlo():
    import trimesh

    m = trimesh.creation.box((40.0, 10.0, 4.0))
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    area, c, mom = surface_moments(v, f)
    pts, _, _ = sample_surface(v, f, 400_000, np.random.default_rng(0))
    d = pts - pts.mean(0)
    np.testing.assert_allclose(mom / area, d.T @ d / len(pts), rtol=0.01, atol=0.3)  # MC noise ~0.07
    w, axes = principal_frame(mom)
    assert w[0] >= w[1] >= w[2]
    np.testing.assert_allclose(np.abs(axes[0]), [1, 0, 0], atol=1e-12)


def test_shrinking_ball_on_a_slab_and_a_ball():
    rng = np.random.default_rng(0)
    # two parallel skins 3 mm apart: every radius is 1.5
    n = 20_000
    xy = rng.uniform(-50, 50, size=(n, 2))
    z = np.where(rng.random(n) < 0.5, 1.5, -1.5)
    pts = np.c_[xy, z]
    nrm = np.c_[np.zeros((n, 2)), np.sign(z)]
    r = shrinking_ball(pts, nrm, r_init=40.0)
    inner = np.all(np.abs(xy) < 40, axis=1)
    np.testing.assert_allclose(r[inner], 1.5, atol=1e-6)
    # solid ball of radius 10: the inscribed ball at every point has radius 10
    u = rng.normal(size=(5000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r = shrinking_ball(10 * u, u, r_init=15.0)
    assert np.median(r) == pytest.approx(10.0, rel=1e-3)


def test_weighted_percentile():
    x = np.array([1.0, 2.0, 3.0, 4.0])
    assert weighted_percentile(x, None, 50) == pytest.approx(2.5)
    assert weighted_percentile(x, np.array([0, 0, 0, 1.0]), 50) == pytest.approx(4.0)


def test_weighted_band_mean_matches_replicated_samples():
    # slow, obviously-correct reference: integer weights = that many copies; the
    # band mean of the copies' quantile function over [q - hw, q + hw] percent
    from paramcad.measure.cloud import _band_mean

    rng = np.random.default_rng(3)
    v = rng.uniform(1.0, 5.0, 37)
    w = rng.integers(1, 6, 37).astype(np.float64)
    rep = np.repeat(v, w.astype(int))
    srt = np.sort(rep)
    for q, hw in ((50.0, 5.0), (90.0, 5.0), (20.0, 10.0)):
        grid = np.linspace(q - hw, q + hw, 200_001)[:-1] + hw / 200_000  # midpoints in percent
        ref = srt[np.minimum((grid / 100.0 * len(srt)).astype(int), len(srt) - 1)].mean()
        got = float(_band_mean(torch.tensor(v), q, hw, torch.tensor(w)))
        assert got == pytest.approx(ref, rel=1e-4)
    # equal weights: close to the unweighted band mean
    eq = float(_band_mean(torch.tensor(v), 50.0, 5.0, torch.ones(37, dtype=torch.float64)))
    assert eq == pytest.approx(float(_band_mean(torch.tensor(v), 50.0, 5.0)), abs=0.3)


def test_mirror_plane_candidates():
    from paramcad.measure.mesh import mirror_plane_normals

    # a 100 x 90 rectangle outline rotated by 10 deg: near-degenerate pair (0, 1)
    th = np.radians(10.0)
    rot = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    g = np.linspace(-0.5, 0.5, 41)
    pts = np.concatenate([np.c_[g * 100, np.full_like(g, s * 45), np.zeros_like(g)] for s in (-1, 1)]
                         + [np.c_[np.full_like(g, s * 50), g * 90, np.zeros_like(g)] for s in (-1, 1)]) @ rot.T
    pts = np.concatenate([pts, pts + [0, 0, 3.0]])
    evals = np.array([1.0, 0.85, 0.01])
    axes = np.eye(3)  # deliberately not the outline's axes
    assert mirror_plane_normals(evals, axes, pts, 0.0).shape == (3, 3)  # off: the axes only
    cand = mirror_plane_normals(evals, axes, pts, 0.5)
    assert cand.shape[0] == 5
    np.testing.assert_allclose(cand[:3], axes)
    sides = rot[:, :2].T  # the outline's side directions
    for sdir in sides:
        assert max(abs(float(c @ sdir)) for c in cand[3:]) > np.cos(np.radians(0.1))


# ---------------------------------------------------------------------------
# bad inputs
# ---------------------------------------------------------------------------


def test_cloud_rejects_bad_input():
    good = torch.tensor(_small_cloud(200))
    with pytest.raises(PointCloudError, match="torch.Tensor"):
        measure_cloud(good.numpy())  # type: ignore[arg-type]
    with pytest.raises(PointCloudError, match="shape"):
        measure_cloud(good[:, :2])
    with pytest.raises(PointCloudError, match="floating"):
        measure_cloud(good.to(torch.int64))
    bad = good.clone()
    bad[3, 1] = float("nan")
    with pytest.raises(PointCloudError, match="NaN"):
        measure_cloud(bad)
    with pytest.raises(PointCloudError, match="at least"):
        measure_cloud(good[:10])
    with pytest.raises(PointCloudError, match="empty batch"):
        measure_cloud(good[None][:0])
    with pytest.raises(PointCloudError, match="normals"):
        measure_cloud(good, normals=torch.ones(5, 3))
    with pytest.raises(PointCloudError, match="at least"):
        measure_points(np.zeros((0, 3)))
    with pytest.raises(PointCloudError):
        measure_points(np.zeros((100, 4)))


def test_mesh_with_unshared_vertices_is_welded(meshes, brep):
    # an STL stores three vertices per triangle
    v, f = meshes["plate"]
    soup = v[f].reshape(-1, 3)
    m = measure_mesh(soup, np.arange(len(soup)).reshape(-1, 3))
    assert m.volume == pytest.approx(brep["plate"].volume, rel=1e-9)


def test_mesh_rejects_bad_input(meshes):
    v, f = meshes["plate"]
    with pytest.raises(GeometryError, match="open"):
        measure_mesh(v, f[1:])
    with pytest.raises(GeometryError, match="outward"):
        measure_mesh(v, f[:, ::-1])
    with pytest.raises(PointCloudError, match="faces"):
        measure_mesh(v, f + len(v))
    with pytest.raises(PointCloudError, match="vertices"):
        measure_mesh(v[:, :2], f)
    vv = v.copy()
    vv[0, 0] = np.inf
    with pytest.raises(PointCloudError, match="NaN or infinite"):
        measure_mesh(vv, f)


def test_solid_rejects_bad_input():
    with pytest.raises(GeometryError, match="None"):
        measure_solid(None)
    with pytest.raises(GeometryError, match="solid"):
        measure_solid(bd.Face.make_rect(10, 10))
    with pytest.raises(GeometryError):
        measure_solid(np.zeros(3))
    shell = bd.Box(10, 10, 10).shells()[0]
    open_shell = bd.Shell(shell.faces()[1:])
    with pytest.raises(GeometryError):
        measure_solid(open_shell)


# ---------------------------------------------------------------------------
# slow
# ---------------------------------------------------------------------------


@slow
def test_broken_offset_solid_is_rejected():
    # build123d offset(..., openings=) on a filleted box returns a two-shell
    # solid that BRepCheck calls valid but whose kernel volume is 9 % off
    b = bd.fillet(bd.Box(120, 60, 30).edges(), 4)
    s = bd.offset(b, amount=-2, openings=b.faces().sort_by(bd.Axis.Z)[-1])
    with pytest.raises(GeometryError, match="volume"):
        measure_solid(s)


@slow
def test_filleted_cup_brep_mesh_cloud():
    outer = bd.fillet(bd.Box(120, 60, 30).edges(), 4)
    inner = bd.Box(116, 56, 30)
    inner = bd.fillet(inner.edges() - inner.faces().sort_by(bd.Axis.Z)[-1].edges(), 2)
    cup = outer - bd.Pos(0, 0, 2) * inner
    m = measure_solid(cup)
    assert m.thickness == pytest.approx(2.0, abs=0.01)
    assert m.length == pytest.approx(120.0, abs=1e-6)
    v, f = tessellate(cup)
    mm = measure_mesh(v, f)
    for p in PARAMETER_NAMES:
        _close(p, getattr(mm, p), getattr(m, p), MESH_TOL)
    pts, _, _ = sample_surface(v, f, 2048, np.random.default_rng(0))
    got = measure_cloud(torch.tensor(pts)).numpy()
    for k, p in enumerate(PARAMETER_NAMES):
        if p == "curvature":  # fillets (r = 2, 4 mm) are below the cloud's resolution: known bias
            assert got[k] < m.curvature
            continue
        _close(p, float(got[k]), getattr(m, p), CLOUD_TOL)


@slow
def test_measure_solid_cost():
    import time

    s = _tube()
    t = time.perf_counter()
    measure_solid(s)
    assert time.perf_counter() - t < 4.0
