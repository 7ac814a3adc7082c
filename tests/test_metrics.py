"""Tests of paramcad.metrics and paramcad.metrics_torch.

Every fast function is compared with a deliberately slow, obviously-correct
reference written here (double loops straight from the definitions), plus
closed-form oracles and hypothesis properties. Small clouds keep the run short.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from paramcad import metrics as M
from paramcad.errors import PointCloudError
from paramcad.metrics_torch import chamfer_torch, nearest_indices_torch, one_sided_distance_torch

# ------------------------------------------------------ slow references


def ref_one_sided(a, b):
    """min_j |a_i - b_j| for every i, by a double loop."""
    return np.array([min(math.dist(p, q) for q in b) for p in a])


def ref_chamfer(a, b, squared=False):
    """The two documented forms, straight from the definitions."""
    d_ab, d_ba = ref_one_sided(a, b), ref_one_sided(b, a)
    if squared:  # paper Formula 3: SUM of the one-sided means of squared distances
        return sum(d * d for d in d_ab) / len(a) + sum(d * d for d in d_ba) / len(b)
    return 0.5 * (sum(d_ab) / len(a) + sum(d_ba) / len(b))  # AVERAGE of the one-sided means


def ref_hausdorff(a, b):
    return max(max(ref_one_sided(a, b)), max(ref_one_sided(b, a)))


def ref_point_to_surface(points, vertices, faces):
    """Every point against every triangle, trimesh's own closest-point routine."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    out = []
    for p in points:
        cp = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(tri), axis=0))
        out.append(np.linalg.norm(cp - p, axis=1).min())
    return np.array(out)


def ref_mmd_cov_1nna(gen, ref, squared=False):
    """PointFlow definitions, loops over the sets."""
    d = [[ref_chamfer(x, y, squared) for y in ref] for x in gen]
    mmd = sum(min(d[i][j] for i in range(len(gen))) for j in range(len(ref))) / len(ref)
    matched = {min(range(len(ref)), key=lambda j: d[i][j]) for i in range(len(gen))}
    cov = len(matched) / len(ref)
    clouds = [(c, True) for c in gen] + [(c, False) for c in ref]
    correct = 0
    for i, (ci, gi) in enumerate(clouds):
        others = [(ref_chamfer(ci, cj, squared), k) for k, (cj, _) in enumerate(clouds) if k != i]
        _, k = min(others)  # ties: lower index
        correct += clouds[k][1] == gi
    return mmd, cov, correct / len(clouds)


def rot(axis, angle):
    """Rodrigues rotation matrix."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def unit_square():
    """[0, 1]^2 at z = 0, two triangles."""
    return np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float), np.array([[0, 1, 2], [0, 2, 3]])


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


# ------------------------------------------------- against the references


@pytest.mark.parametrize("shape", [((1, 3), (1, 3)), ((7, 3), (13, 3)), ((40, 3), (25, 3))])
def test_one_sided_chamfer_hausdorff_match_bruteforce(rng, shape):
    a, b = rng.normal(size=shape[0]) * 10, rng.normal(size=shape[1]) * 10
    np.testing.assert_allclose(M.one_sided_distance(a, b), ref_one_sided(a, b), rtol=1e-12)
    assert M.chamfer(a, b) == pytest.approx(ref_chamfer(a, b), rel=1e-12)
    assert M.chamfer(a, b, squared=True) == pytest.approx(ref_chamfer(a, b, True), rel=1e-12)
    assert M.hausdorff(a, b) == pytest.approx(ref_hausdorff(a, b), rel=1e-12)
    assert M.one_sided_hausdorff(a, b) == pytest.approx(max(ref_one_sided(a, b)), rel=1e-12)
    assert M.one_sided_mean(a, b) == pytest.approx(np.mean(ref_one_sided(a, b)), rel=1e-12)
    assert M.one_sided_mean(a, b, squared=True) == pytest.approx(np.mean(ref_one_sided(a, b) ** 2), rel=1e-12)


def test_distance_stats(rng):
    d = rng.random(101)
    s = M.distance_stats(d)
    assert s["mean"] == pytest.approx(d.mean()) and s["max"] == d.max()
    assert s["median"] == pytest.approx(np.sort(d)[50])
    assert s["rms"] == pytest.approx(math.sqrt((d**2).mean()))
    assert s["median"] <= s["p90"] <= s["p95"] <= s["max"]


@pytest.mark.parametrize("mesh", ["sphere", "sliver_cylinder", "noisy_sphere"])
def test_point_to_surface_matches_bruteforce(rng, mesh):
    if mesh == "sliver_cylinder":  # long thin triangles: the bounding spheres are loose
        m = trimesh.creation.cylinder(radius=3.0, height=80.0, sections=12)
    else:
        m = trimesh.creation.icosphere(subdivisions=1, radius=5.0)
        if mesh == "noisy_sphere":
            m.vertices = m.vertices + rng.normal(0, 0.4, m.vertices.shape)
    near = M.sample_surface(m.vertices, m.faces, 60, rng) + rng.normal(0, 0.3, (60, 3))
    far = rng.normal(0, 15, (30, 3))  # inside, outside and far away
    pts = np.vstack([near, far, m.vertices[:5]])
    got = M.point_to_surface(pts, m.vertices, m.faces)
    np.testing.assert_allclose(got, ref_point_to_surface(pts, m.vertices, m.faces), rtol=1e-7, atol=1e-9)
    # a distance to the surface is never more than to any point of it
    assert np.all(got <= M.one_sided_distance(pts, m.vertices) + 1e-12)


def test_mesh_distance_reused_and_closest(rng):
    """One tree, several batches: the same distances as the one-shot call; the nearest
    triangle and point agree with the distance (|p - c| = d, c on that triangle)."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=5.0)
    md = M.MeshDistance(m.vertices, m.faces)
    for _ in range(2):
        pts = rng.normal(0, 6, (40, 3))
        d, tri, near = md.closest(pts)
        np.testing.assert_allclose(d, ref_point_to_surface(pts, m.vertices, m.faces), rtol=1e-7, atol=1e-9)
        np.testing.assert_allclose(md(pts), M.point_to_surface(pts, m.vertices, m.faces), rtol=0, atol=0)
        np.testing.assert_allclose(np.linalg.norm(pts - near, axis=1), d, atol=1e-9)
        own = trimesh.triangles.closest_point(m.vertices[m.faces[tri]], pts)
        np.testing.assert_allclose(own, near, atol=1e-9)


def test_point_to_surface_degenerate_triangles(rng):
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [3, 3, 3]], float)
    f = np.array([[0, 1, 2], [0, 1, 3], [4, 4, 4]])  # collinear, proper, a single point
    pts = rng.normal(0, 2, (25, 3))
    np.testing.assert_allclose(M.point_to_surface(pts, v, f), ref_point_to_surface(pts, v, f), atol=1e-9)


@pytest.mark.parametrize("squared", [False, True])
def test_pairwise_and_mmd_cov_1nna_match_definitions(rng, squared):
    gen = [rng.normal(size=(int(rng.integers(5, 12)), 3)) for _ in range(4)]
    ref = [rng.normal(size=(int(rng.integers(5, 12)), 3)) + 0.3 for _ in range(5)]
    d = M.pairwise_chamfer(gen, ref, squared)
    np.testing.assert_allclose(d, [[ref_chamfer(x, y, squared) for y in ref] for x in gen], rtol=1e-12)
    dd = M.pairwise_chamfer(ref, squared=squared)
    np.testing.assert_allclose(dd, [[ref_chamfer(x, y, squared) for y in ref] for x in ref], rtol=1e-12, atol=0)
    out = M.mmd_cov_1nna(gen, ref, squared, return_matrices=True)
    mmd, cov, nna = ref_mmd_cov_1nna(gen, ref, squared)
    assert out["mmd_cd"] == pytest.approx(mmd, rel=1e-12)
    assert out["cov_cd"] == pytest.approx(cov)
    assert out["1nna_cd"] == pytest.approx(nna)
    np.testing.assert_allclose(out["d_gr"], d)


def test_mmd_cov_1nna_oracles(rng):
    ref = [rng.normal(size=(30, 3)) + 10 * k for k in range(4)]
    same = M.mmd_cov_1nna([r.copy() for r in ref], ref)
    assert same["mmd_cd"] == 0.0 and same["cov_cd"] == 1.0
    # every generated copy has its twin (distance 0) as nearest neighbour: all misclassified
    assert same["1nna_cd"] == 0.0
    far = M.mmd_cov_1nna([r + 1000.0 for r in ref], ref)  # generated set far away: told apart
    assert far["1nna_cd"] == 1.0
    collapsed = M.mmd_cov_1nna([ref[0].copy() for _ in range(4)], ref)  # mode collapse
    assert collapsed["cov_cd"] == 0.25


# ------------------------------------------------------ analytic oracles


def test_chamfer_of_itself_is_zero(rng):
    x = rng.normal(size=(500, 3)) * 50
    assert M.chamfer(x, x) == 0.0 and M.chamfer(x, x, squared=True) == 0.0
    assert M.hausdorff(x, x) == 0.0
    assert M.chamfer(x, x[::-1]) == 0.0  # order does not matter


def test_chamfer_normal_shift_of_plane_sample_is_the_shift(rng):
    plane = np.c_[rng.random((2000, 2)) * 100.0, np.zeros(2000)]
    d = 0.05  # mm, far below the sample spacing (~2 mm)
    shifted = plane + [0, 0, d]
    assert M.chamfer(plane, shifted) == pytest.approx(d, rel=1e-9)
    assert M.chamfer(plane, shifted, squared=True) == pytest.approx(2 * d * d, rel=1e-9)  # Formula 3 sums
    # a small shift in any direction: the own copy is nearest for almost every point
    v = np.array([0.3, -0.4, 1.2])
    v = v / np.linalg.norm(v) * 1e-3
    assert M.chamfer(plane, plane + v) == pytest.approx(np.linalg.norm(v), rel=1e-3)
    assert M.hausdorff(plane, plane + v) == pytest.approx(np.linalg.norm(v), rel=1e-9)


def test_hausdorff_outlier(rng):
    x = rng.normal(size=(300, 3))
    outlier = np.array([[10.0, -7.0, 3.0]])
    expected = np.linalg.norm(x - outlier, axis=1).min()
    y = np.vstack([x, outlier])
    assert M.hausdorff(x, y) == pytest.approx(expected, rel=1e-12)
    assert M.one_sided_hausdorff(y, x) == pytest.approx(expected, rel=1e-12)
    assert M.one_sided_hausdorff(x, y) == 0.0


def test_point_to_surface_unit_square_heights(rng):
    v, f = unit_square()
    xy = rng.random((50, 2)) * 0.98 + 0.01
    h = rng.normal(0, 2, 50)
    h[:3] = [0.0, 1e-9, -1e-12]  # exact to the triangle, not to a sample
    got = M.point_to_surface(np.c_[xy, h], v, f)
    np.testing.assert_allclose(got, np.abs(h), rtol=1e-12, atol=1e-15)
    # beside the square: distance to the nearest edge or corner
    pts = np.array([[2.0, 0.5, 0.0], [-0.5, 0.5, 2.0], [2.0, 2.0, 0.0], [0.5, -3.0, 4.0]])
    np.testing.assert_allclose(M.point_to_surface(pts, v, f), [1.0, math.hypot(0.5, 2), math.sqrt(2), 5.0])


def test_point_to_surface_inside_box(rng):
    ext = np.array([120.0, 60.0, 8.0])
    box = trimesh.creation.box(extents=ext)
    p = (rng.random((200, 3)) - 0.5) * ext * 0.99
    expected = (ext / 2 - np.abs(p)).min(axis=1)
    np.testing.assert_allclose(M.point_to_surface(p, box.vertices, box.faces), expected, rtol=1e-12, atol=1e-12)


def test_sample_surface_uniform_by_area_and_deterministic():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 0, 0], [8, 0, 0], [5, 2, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])  # areas 0.5 and 3
    s = M.sample_surface(v, f, 20_000, rng=7)
    assert np.array_equal(s, M.sample_surface(v, f, 20_000, rng=7))
    assert np.mean(s[:, 0] >= 5) == pytest.approx(3 / 3.5, abs=0.01)
    assert M.point_to_surface(s[:500], v, f).max() < 1e-12  # on the surface


# ---------------------------------------------------------------------- ICP


def asymmetric_cloud(rng, n=400):
    x = rng.normal(size=(n, 3)) * [30.0, 12.0, 4.0]
    x[:, 2] += 0.02 * x[:, 0] ** 2  # bent: no mirror symmetry to fall into
    return x


def test_icp_recovers_rigid_motion(rng):
    x = asymmetric_cloud(rng)
    r, t = rot([1, 2, -0.5], math.radians(12)), np.array([3.0, -1.5, 2.0])
    y = x @ r.T + t
    transform, aligned, rms = M.icp(x, y)
    np.testing.assert_allclose(transform[:3, :3], r, atol=1e-6)
    np.testing.assert_allclose(transform[:3, 3], t, atol=1e-6)
    np.testing.assert_allclose(aligned, y, atol=1e-6)
    assert rms < 1e-6
    again = M.icp(x, y)  # deterministic
    assert np.array_equal(again[0], transform) and again[2] == rms


def test_icp_prealign_handles_large_rotation(rng):
    x = asymmetric_cloud(rng)
    r, t = rot([-0.3, 0.8, 0.5], math.radians(150)), np.array([50.0, 20.0, -10.0])
    y = (x @ r.T + t)[rng.permutation(len(x))]  # correspondences unknown
    transform, aligned, rms = M.icp(x, y, prealign=True)
    np.testing.assert_allclose(transform[:3, :3], r, atol=1e-6)
    np.testing.assert_allclose(transform[:3, 3], t, atol=1e-6)
    assert rms < 1e-6
    assert M.icp(x, y)[2] > 1.0  # plain ICP from identity is stuck in a local minimum


def test_icp_never_reflects_and_reports_rms(rng):
    x = asymmetric_cloud(rng, 200)
    mirrored = x * [1, 1, -1]
    transform, aligned, rms = M.icp(x, mirrored, prealign=True)
    assert np.linalg.det(transform[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(transform[:3, :3] @ transform[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(aligned, x @ transform[:3, :3].T + transform[:3, 3])
    assert rms == pytest.approx(math.sqrt(np.mean(ref_one_sided(aligned, mirrored) ** 2)), rel=1e-9)


def test_icp_from_init(rng):
    x = asymmetric_cloud(rng, 200)
    r, t = rot([0, 0, 1], math.radians(170)), np.array([1.0, 2.0, 3.0])
    init = np.eye(4)
    init[:3, :3], init[:3, 3] = rot([0, 0.1, 1], math.radians(165)), t + 0.5
    transform, _, rms = M.icp(x, x @ r.T + t, init=init)
    np.testing.assert_allclose(transform[:3, :3], r, atol=1e-6)
    assert rms < 1e-6


# ---------------------------------------------------------- sampling floor


def sphere_sampler(n, rng):
    p = rng.normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_sampling_floor_sphere_decreases_with_n():
    floors = [M.sampling_floor(sphere_sampler, n, trials=3, seed=0)[0] for n in (64, 256, 1024, 4096)]
    assert all(a > b for a, b in zip(floors, floors[1:]))
    # mean nearest-neighbour distance of a uniform sample of density n/A is ~ 0.5 sqrt(A/n)
    assert floors[-1] == pytest.approx(0.5 * math.sqrt(4 * math.pi / 4096), rel=0.1)
    assert M.sampling_floor(sphere_sampler, 256, trials=3, seed=0) == M.sampling_floor(
        sphere_sampler, 256, trials=3, seed=0
    )


def test_sampling_floor_mesh_matches_analytic_sampler():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    mean_mesh, std_mesh = M.sampling_floor_mesh(sphere.vertices, sphere.faces, 1024, trials=4)
    mean_ref, std_ref = M.sampling_floor(sphere_sampler, 1024, trials=4)
    assert mean_mesh == pytest.approx(mean_ref, rel=0.05)
    assert 0 < std_mesh < 0.1 * mean_mesh
    sq = M.sampling_floor_mesh(sphere.vertices, sphere.faces, 1024, trials=2, squared=True)[0]
    assert sq == pytest.approx(2 * (1 / (math.pi * 1024 / (4 * math.pi))), rel=0.15)  # 2 E[r^2] = 2 A / (pi n)


def test_sampling_floor_checks_sampler_output():
    with pytest.raises(PointCloudError, match="sample_fn output"):
        M.sampling_floor(lambda n, rng: np.zeros((n, 2)), 10)
    with pytest.raises(PointCloudError, match="sample_fn output"):
        M.sampling_floor(lambda n, rng: np.zeros((n + 1, 3)), 10)


# -------------------------------------------------------------------- torch


def as_t(x, dtype=torch.float64, grad=False):
    return torch.tensor(np.asarray(x), dtype=dtype, requires_grad=grad)


@pytest.mark.parametrize("search", ["kdtree", "brute"])
@pytest.mark.parametrize("squared", [False, True])
def test_chamfer_torch_equals_numpy(rng, search, squared):
    a, b = rng.normal(size=(300, 3)) * 20, rng.normal(size=(170, 3)) * 20
    got = chamfer_torch(as_t(a), as_t(b), squared=squared, search=search)
    assert got.shape == () and got.item() == pytest.approx(M.chamfer(a, b, squared), rel=1e-12)
    # tiny blocks (fewer than one row of distances) give the same answer
    tiny = chamfer_torch(as_t(a), as_t(b), squared=squared, search="brute", chunk_size=7)
    assert tiny.item() == pytest.approx(got.item(), rel=1e-12)
    # batched: one value per pair
    ab = np.stack([a[:150], a[150:]])
    bb = np.stack([b[:80], b[80:160]])
    out = chamfer_torch(as_t(ab), as_t(bb), squared=squared, search=search, chunk_size=1000)
    assert out.shape == (2,)
    np.testing.assert_allclose(out.numpy(), [M.chamfer(ab[i], bb[i], squared) for i in range(2)], rtol=1e-12)
    d = one_sided_distance_torch(as_t(a), as_t(b), squared=squared, search=search)
    np.testing.assert_allclose(d.numpy(), M.one_sided_distance(a, b) ** (2 if squared else 1), rtol=1e-12)


def test_chamfer_torch_float32_close_to_numpy(rng):
    a, b = rng.normal(size=(500, 3)) * 50 + 100, rng.normal(size=(400, 3)) * 50 + 100
    for search in ("kdtree", "brute"):
        got = chamfer_torch(as_t(a, torch.float32), as_t(b, torch.float32), search=search)
        assert got.dtype == torch.float32 and got.item() == pytest.approx(M.chamfer(a, b), rel=1e-5)


def test_nearest_indices_torch(rng):
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(30, 3))
    expected = [int(np.argmin(np.linalg.norm(b - p, axis=1))) for p in a]
    for search in ("kdtree", "brute"):
        assert nearest_indices_torch(as_t(a), as_t(b), search=search, chunk_size=11).tolist() == expected


@pytest.mark.parametrize("search", ["kdtree", "brute"])
@pytest.mark.parametrize("squared", [False, True])
def test_chamfer_torch_gradcheck(rng, search, squared):
    a, b = as_t(rng.normal(size=(6, 3)), grad=True), as_t(rng.normal(size=(5, 3)), grad=True)
    assert torch.autograd.gradcheck(lambda x, y: chamfer_torch(x, y, squared, 4, search), (a, b))
    ab, bb = as_t(rng.normal(size=(2, 4, 3)), grad=True), as_t(rng.normal(size=(2, 5, 3)), grad=True)
    assert torch.autograd.gradcheck(lambda x, y: chamfer_torch(x, y, squared, 4, search), (ab, bb))


def test_chamfer_torch_gradient_at_zero_is_finite(rng):
    x = as_t(rng.normal(size=(20, 3)), grad=True)
    loss = chamfer_torch(x, x.detach().clone())
    loss.backward()
    assert loss.item() == 0.0 and torch.isfinite(x.grad).all() and x.grad.abs().max() == 0.0


def test_chamfer_torch_descends(rng):
    target = as_t(rng.normal(size=(64, 3)))
    x = as_t(rng.normal(size=(64, 3)) + 2.0, grad=True)
    opt = torch.optim.SGD([x], lr=16.0)  # the loss is a mean: per-point gradients scale as 1 / n
    first = None
    for _ in range(30):
        opt.zero_grad()
        loss = chamfer_torch(x, target, squared=True)
        first = loss.item() if first is None else first
        loss.backward()
        opt.step()
    assert loss.item() < 0.2 * first


# ------------------------------------------------------------- bad inputs

BAD = {
    "empty": np.zeros((0, 3)),
    "nan": np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 2.0]]),
    "inf": np.array([[np.inf, 0.0, 0.0]]),
    "shape_n2": np.zeros((4, 2)),
    "one_d": np.zeros(3),
    "three_d": np.zeros((2, 4, 3)),
    "text": "points",
}
GOOD = np.random.default_rng(0).normal(size=(10, 3))
V_SQ, F_SQ = unit_square()

CALLS = {
    "chamfer-a": (lambda x: M.chamfer(x, GOOD), "a"),
    "chamfer-b": (lambda x: M.chamfer(GOOD, x, squared=True), "b"),
    "one_sided_distance-b": (lambda x: M.one_sided_distance(GOOD, x), "b"),
    "hausdorff-a": (lambda x: M.hausdorff(x, GOOD), "a"),
    "one_sided_hausdorff-b": (lambda x: M.one_sided_hausdorff(GOOD, x), "b"),
    "point_to_surface-points": (lambda x: M.point_to_surface(x, V_SQ, F_SQ), "points"),
    "point_to_surface-vertices": (lambda x: M.point_to_surface(GOOD, x, F_SQ), "vertices"),
    "icp-source": (lambda x: M.icp(x, GOOD), "source"),
    "icp-target": (lambda x: M.icp(GOOD, x), "target"),
    "sample_surface-vertices": (lambda x: M.sample_surface(x, F_SQ, 10), "vertices"),
    "pairwise-b": (lambda x: M.pairwise_chamfer([GOOD], [GOOD, x]), r"clouds_b\[1\]"),
    "mmd-generated": (lambda x: M.mmd_cov_1nna([GOOD, x], [GOOD]), r"generated\[1\]"),
    "mmd-reference": (lambda x: M.mmd_cov_1nna([GOOD], [x, GOOD]), r"reference\[0\]"),
}


@pytest.mark.parametrize("bad", list(BAD))
@pytest.mark.parametrize("call", list(CALLS))
def test_bad_point_clouds_raise_naming_the_argument(call, bad):
    fn, name = CALLS[call]
    with pytest.raises(PointCloudError, match=rf"^{name}:"):
        fn(BAD[bad])


@pytest.mark.parametrize(
    "faces",
    [np.zeros((0, 3), int), np.array([[0, 1, 4]]), np.array([[0, 1, -1]]), np.array([[0.0, 1.0, 2.0]]), np.zeros((2, 4), int)],
)
def test_bad_faces_raise(faces):
    with pytest.raises(PointCloudError, match="^faces:"):
        M.point_to_surface(GOOD, V_SQ, faces)


@pytest.mark.parametrize(
    "bad", [torch.zeros(0, 3), torch.tensor([[float("nan"), 0.0, 0.0]]), torch.zeros(4, 2), torch.zeros(5, 3, dtype=torch.long), np.zeros((4, 3))]
)
def test_torch_bad_inputs_raise_naming_the_argument(bad):
    good = torch.zeros(4, 3)
    with pytest.raises(PointCloudError, match="^a:"):
        chamfer_torch(bad, good)
    with pytest.raises(PointCloudError, match="^b:"):
        chamfer_torch(good, bad)


def test_torch_mismatched_batches_raise():
    with pytest.raises(PointCloudError, match="^b:"):
        chamfer_torch(torch.zeros(2, 4, 3), torch.zeros(3, 4, 3))
    with pytest.raises(PointCloudError, match="^b:"):
        chamfer_torch(torch.zeros(2, 4, 3), torch.zeros(4, 3))
    with pytest.raises(ValueError, match="search"):
        chamfer_torch(torch.zeros(4, 3), torch.zeros(4, 3), search="octree")


def test_other_bad_arguments_raise():
    with pytest.raises(PointCloudError, match="^generated:"):
        M.mmd_cov_1nna([], [GOOD])
    with pytest.raises(PointCloudError, match="at least 3"):
        M.mmd_cov_1nna([GOOD], [GOOD])
    with pytest.raises(ValueError, match="max_iter"):
        M.icp(GOOD, GOOD, max_iter=0)
    with pytest.raises(ValueError, match="init"):
        M.icp(GOOD, GOOD, init=np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="not both"):
        M.icp(GOOD, GOOD, init=np.eye(4), prealign=True)
    with pytest.raises(ValueError, match="trials"):
        M.sampling_floor(sphere_sampler, 10, trials=0)
    with pytest.raises(PointCloudError, match="zero surface area"):
        M.sample_surface(np.zeros((3, 3)), [[0, 1, 2]], 5)


# ------------------------------------------------------ module hygiene


def test_import_is_light_and_all_is_complete():
    code = "import sys, paramcad.metrics as m; assert 'torch' not in sys.modules; print(len(m.__all__))"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=60)
    for name in M.__all__:
        assert getattr(M, name) is not None
    assert M.chamfer_torch is chamfer_torch


# ------------------------------------------------------------ properties

clouds = arrays(
    np.float64,
    st.tuples(st.integers(1, 12), st.just(3)),
    elements=st.floats(-100, 100, allow_nan=False, allow_infinity=False),
)


@settings(max_examples=40, deadline=None)
@given(a=clouds, b=clouds)
def test_property_chamfer_nonnegative_symmetric(a, b):
    for squared in (False, True):
        ab, ba = M.chamfer(a, b, squared), M.chamfer(b, a, squared)
        assert ab >= 0.0
        assert ab == pytest.approx(ba, rel=1e-12, abs=1e-12)
    assert M.hausdorff(a, b) == M.hausdorff(b, a)


@settings(max_examples=40, deadline=None)
@given(a=clouds)
def test_property_chamfer_of_itself_is_zero(a):
    assert M.chamfer(a, a) == 0.0 and M.chamfer(a, a, squared=True) == 0.0 and M.hausdorff(a, a) == 0.0


@settings(max_examples=40, deadline=None)
@given(a=clouds, b=clouds)
def test_property_hausdorff_bounds_the_means(a, b):
    h = M.hausdorff(a, b)
    slack = 1e-9 * (1 + h)
    assert h + slack >= M.one_sided_mean(a, b) and h + slack >= M.one_sided_mean(b, a)
    assert h + slack >= M.chamfer(a, b)
    assert h * h + slack * (1 + h) >= 0.5 * M.chamfer(a, b, squared=True)
