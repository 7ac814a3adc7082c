"""Evaluation pieces: metrics against slow references, primitive truth on an analytic solid, features."""

from __future__ import annotations

import numpy as np
import pytest

from paramcad.benchmarks.semantics import consistency, label_metrics


def test_label_metrics_match_a_slow_reference() -> None:
    rng = np.random.default_rng(3)
    truth = (rng.random((40, 50)) < 0.3).astype(float)
    probs = np.clip(truth * 0.7 + rng.random((40, 50)) * 0.5, 0, 1)
    m = label_metrics(probs, truth)
    for j in (0, 7, 49):
        tp = sum(1 for i in range(40) if probs[i, j] >= 0.5 and truth[i, j] == 1)
        fp = sum(1 for i in range(40) if probs[i, j] >= 0.5 and truth[i, j] == 0)
        fn = sum(1 for i in range(40) if probs[i, j] < 0.5 and truth[i, j] == 1)
        tn = 40 - tp - fp - fn
        from paramcad.spec.labels import LABEL_NAMES

        got = m["per_label"][LABEL_NAMES[j]]
        assert got["accuracy"] == pytest.approx((tp + tn) / 40)
        if tp + fp:
            assert got["precision"] == pytest.approx(tp / (tp + fp))
        if tp + fn:
            assert got["recall"] == pytest.approx(tp / (tp + fn))
    assert m["overall_accuracy"] == pytest.approx(((probs >= 0.5) == (truth > 0.5)).mean())
    assert np.trace(m["confusion"]) == pytest.approx(((probs >= 0.5) & (truth > 0.5)).sum())


def test_consistency_is_cosine() -> None:
    t = np.array([[1.0, 0, 1, 0], [1, 1, 0, 0]])
    assert consistency(t, t) == pytest.approx([1.0, 1.0])
    p = np.array([[1.0, 1, 0, 0], [0, 0, 1, 1]])
    assert consistency(p, t) == pytest.approx([0.5, 0.0])


def test_primitive_detection_on_an_analytic_solid() -> None:
    """A 120 x 80 x 20 mm block with an r = 10 mm through hole: 6 planes and 1 cylinder, known exactly."""
    bd = pytest.importorskip("build123d")
    from paramcad.primitives import detect_primitives
    from paramcad.semantics.primitive_eval import sample_faces, score_detections, truth_surfaces

    solid = bd.Box(120, 80, 20) - bd.Cylinder(10, 20)
    surfaces, faces, owner = truth_surfaces(solid)
    assert sorted(s.kind for s in surfaces) == ["cylinder"] + ["plane"] * 6
    hole = next(s for s in surfaces if s.kind == "cylinder")
    assert hole.radius == pytest.approx(10.0) and abs(hole.axis[2]) == pytest.approx(1.0)
    for n in (2048, 16384):
        pts, nrm, sid = sample_faces(faces, owner, n, seed=1)
        assert (sid >= 0).all()
        diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
        dets = detect_primitives(pts, nrm, distance_threshold=0.006 * diag, min_support=0.015 * n, seed=0)
        sc = score_detections(dets, surfaces, sid, pts, 0.015 * n, 120.0)
        assert sc.n_truth == 7  # every face carries far more than min_support points
        assert sc.n_found == 7 and sc.n_false == 0, (n, sc)
        assert max(sc.plane_normal_deg) < 0.5
        assert len(sc.hole_radius_mm) == 1  # r = 10 <= 0.1 x 120 mm: a hole
        assert sc.hole_radius_mm[0] < 0.2 and sc.hole_centre_mm[0] < 0.2


def test_primitive_features_see_planes_and_cylinders() -> None:
    pytest.importorskip("torch")
    from paramcad.semantics.features import FEATURE_NAMES, primitive_features

    rng = np.random.default_rng(0)
    # a closed cylinder can: r = 40 mm, h = 100 mm, wall surface plus two caps
    t = rng.uniform(0, 2 * np.pi, 1500)
    side = np.column_stack([40 * np.cos(t), 40 * np.sin(t), rng.uniform(0, 100, 1500)])
    r = 40 * np.sqrt(rng.random(548))
    a = rng.uniform(0, 2 * np.pi, 548)
    caps = np.column_stack([r * np.cos(a), r * np.sin(a), np.where(np.arange(548) % 2, 0.0, 100.0)])
    f = dict(zip(FEATURE_NAMES, primitive_features(np.vstack([side, caps]))))
    assert f["cylinder_share"] > 0.5 and f["log_n_planes"] > 0
    assert f["largest_cylinder_radius"] == pytest.approx(0.4, abs=0.05)  # 40 / 100 mm
    assert np.exp(f["log_extent_0"]) == pytest.approx(100.0, rel=0.05)


def test_estimate_normals_on_a_sphere_and_a_crease() -> None:
    """PyTorch3D-style oracle: sphere normals are the points themselves; variation peaks on a crease."""
    from paramcad.primitives import direction_clusters, estimate_normals

    rng = np.random.default_rng(2)
    v = rng.normal(size=(3000, 3))
    sphere = 50 * v / np.linalg.norm(v, axis=1, keepdims=True)
    n, var = estimate_normals(sphere, 16)
    assert np.median(np.abs((n * sphere / 50).sum(1))) > 0.999
    assert np.median(var) < 0.01
    # two half-planes meeting at a right angle along the y axis
    a = np.column_stack([rng.uniform(0, 50, 2000), rng.uniform(-50, 50, 2000), np.zeros(2000)])
    b = np.column_stack([np.zeros(2000), rng.uniform(-50, 50, 2000), rng.uniform(0, 50, 2000)])
    pts = np.vstack([a, b])
    _, var = estimate_normals(pts, 16)
    dist = np.maximum(pts[:, 0], pts[:, 2])  # distance to the crease (one coordinate is 0)
    near = dist < 1.0
    far = dist > 10.0
    assert np.median(var[near]) > 10 * np.median(var[far]) + 1e-6
    c = direction_clusters(np.array([[0, 0, 1.0], [0, 0, -1.0], [0.05, 0, 1.0], [1.0, 0, 0]]), angle_deg=10)
    assert len(c) == 2


def _blend_fits(solid, n: int, max_radius: float):
    from paramcad.primitives import detect_primitives
    from paramcad.semantics.blends import BlendConfig, detected_blends, fit_blends
    from paramcad.semantics.primitive_eval import face_radii, sample_faces, truth_surfaces

    _, faces, owner = truth_surfaces(solid)
    kind, radius = face_radii(faces)
    pts, nrm, fid = sample_faces(faces, np.arange(len(faces)), n, seed=3)
    diag = float(np.linalg.norm(np.ptp(pts, axis=0)))
    thr = 0.006 * diag
    dets = detect_primitives(pts, nrm, distance_threshold=thr, min_support=0.015 * n, seed=0)
    fits = fit_blends(pts, nrm, dets, thr, BlendConfig(max_radius=max_radius))
    return fits, detected_blends(dets, max_radius, thr), fid, kind, radius


def test_blend_radii_of_a_filleted_block_and_a_filleted_boss() -> None:
    """Straight fillets (r = 6 mm, cylinders between two planes) and a boss fillet
    (r = 3 mm, a torus between a plate and a cylinder): the fitted radii are the
    B-Rep radii; a chamfered block has no blend."""
    bd = pytest.importorskip("build123d")
    from paramcad.semantics.primitive_eval import score_blends

    box = bd.Box(100, 60, 30)
    filleted = bd.fillet(box.edges().filter_by(bd.Axis.Z), radius=6.0)
    fits, cyl, fid, kind, radius = _blend_fits(filleted, 16384, 10.0)
    found = fits + cyl
    assert found, "no blend on the four rounded vertical edges"
    sc = score_blends(found, fid, kind, radius, (6.0,), 8)
    assert sc.n_truth == 4 and sc.n_found >= 3 and sc.n_false == 0, sc
    assert max(sc.radius_error_mm) < 0.3  # 5 % of r

    plate = bd.Box(120, 120, 10)
    boss = bd.Pos(0, 0, 15) * bd.Cylinder(15, 20)
    part = plate + boss
    ring = part.edges().filter_by(bd.GeomType.CIRCLE).sort_by(bd.Axis.Z)
    ring = [e for e in ring if abs(e.center().Z - 5.0) < 1e-6]
    boss_part = bd.fillet(ring, radius=3.0)
    fits, _, fid, kind, radius = _blend_fits(boss_part, 16384, 12.0)
    sc = score_blends(fits, fid, kind, radius, (3.0,), 8)
    assert sc.n_truth == 1 and sc.n_found == 1, (sc, [(f.radius, f.section) for f in fits])
    revolved = [f for f in fits if f.section == "revolved"]
    assert revolved and abs(revolved[0].radius - 3.0) < 0.15
    assert np.allclose(np.abs(revolved[0].axis), [0, 0, 1], atol=1e-3)

    chamfered = bd.chamfer(box.edges().filter_by(bd.Axis.Z), length=6.0)
    fits, cyl, *_ = _blend_fits(chamfered, 16384, 10.0)
    assert fits == [] and cyl == []


def test_tangent_circle_keeps_the_arc_most_points_fit() -> None:
    """Outer (r = 6 mm, 60 points) and inner (r = 4 mm, 40 points) fillet of a
    2 mm wall share their centre; both pass the per-point test against the
    outer faces x = 0, y = 0, and the consensus returns the outer radius exactly."""
    from paramcad.semantics.blends import BlendConfig, _arc_share, _tangent_circle

    centre = np.array([6.0, 6.0])
    th_o = np.linspace(np.pi, 1.5 * np.pi, 60)
    th_i = np.linspace(np.pi, 1.5 * np.pi, 40)
    nu = np.vstack([np.column_stack([np.cos(th_o), np.sin(th_o)]), np.column_stack([np.cos(th_i), np.sin(th_i)])])
    xy = np.vstack([centre + 6.0 * nu[:60], centre + 4.0 * nu[60:]])
    nn, off = np.eye(2), np.zeros(2)
    fit = _tangent_circle(xy, nu, nn, off, 50.0, 1.0)
    assert fit is not None
    c, r, rms, used = fit
    assert r == pytest.approx(6.0, abs=1e-6) and np.allclose(c, centre, atol=1e-6) and rms < 1e-6
    assert used[:60].all() and not used[60:].any()
    assert _arc_share(xy[used], nu[used], c, nn, off, BlendConfig()) == pytest.approx(1.0)
    # a sharp corner: points on the two faces only, normals the faces' own
    pts = np.vstack([np.column_stack([np.zeros(10), np.linspace(1, 4, 10)]),
                     np.column_stack([np.linspace(1, 4, 10), np.zeros(10)])])
    nrm = np.vstack([np.tile([-1.0, 0.0], (10, 1)), np.tile([0.0, -1.0], (10, 1))])
    sharp = _tangent_circle(pts, nrm, nn, off, 50.0, 1.0)
    assert sharp is None or _arc_share(pts[sharp[3]], nrm[sharp[3]], sharp[0], nn, off, BlendConfig()) == 0.0
