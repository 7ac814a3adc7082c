"""The point-cloud g(.) at 2,048 points against the exact B-Rep value on every family.

Parts: seeds 0 and 1 of every family (``make_part``: built and measured exactly),
each sampled at 2,048 points. Bounds are the errors measured on these 14 parts
(2026-12-12, see BOUNDS) with a margin of ~1.5x, never below the dataset-wide
mean error of docs/parameters.md ("Agreement on the part families", 1,200
parts), so a regression shows. Separate bounds hold the known resolution
limits documented there: curvature misses fillets below ~2 sample spacings,
local thickness misses flanges and end caps a few spacings wide (motor can,
radome, control knob).
"""

import numpy as np
import pytest

from generators import FAMILIES
from paramcad.measure import measure_points
from paramcad.parts import make_part
from paramcad.sampling import sample_solid
from paramcad.spec import PARAMETER_NAMES

# Errors measured on these parts (2026-12-12, cloud - B-Rep): length <= 2 %,
# thickness <= 9.4 % (control knob), volume <= 14 % (device shell), symmetry
# <= 0.044, curvature <= 0.055 except 0.144 on mounting_bracket seed 0 (a
# ribbed part: nearly every fit is a crease, and the fallback to all fits reads
# 0.16 for 0.017), local thickness <= 12.5 % except 63 % on motor_can seed 1.
# parameter: ("rel" | "abs", bound on every part)
BOUNDS = {
    "length": ("rel", 0.03),
    "thickness": ("rel", 0.15),
    "symmetry": ("abs", 0.07),
    "volume": ("rel", 0.21),
    "curvature": ("abs", 0.08),
}
CURVATURE_BOUND = {"mounting_bracket": 0.2}
# local thickness (P90): relative bound per family. The motor can's P90 is its
# flange / front cap (3-8 mm thick, 10-25 mm wide: 1-3 sample spacings), below
# what 2,048 points resolve: the cloud reads the can wall there (1.79 for 4.85)
LOCAL_BOUND = {"motor_can": 0.7}
LOCAL_DEFAULT = 0.19
# radome seed 1: all three eigenvalues of the cloud's covariance (rho_k^2-weighted,
# as measure_points reads it) lie within degenerate_axis_tol (gaps 0.19, 0.01) but
# not the B-Rep's (0.23, 0.00), so the frame rules differ (docs/parameters.md, "The
# frame"): length 198 vs 176, symmetry 0.15 vs 0.97. A definition issue, held by
# its own test below.
FRAME_FLIPS = {("radome", 1)}


@pytest.fixture(scope="module")
def errors():
    import torch

    torch.set_num_threads(1)
    out = {}
    for name in FAMILIES:
        for seed in (0, 1):
            part = make_part(name, seed)
            pts = sample_solid(part.solid, 2048, seed)[0]
            exact = part.measurement.to_array()
            out[(name, seed)] = (measure_points(pts).to_array(), exact)
    return out


def _col(errors, name):
    k = PARAMETER_NAMES.index(name)
    rows = list(errors.values())
    return np.array([e[0][k] for e in rows]), np.array([e[1][k] for e in rows])


def test_every_family_is_measured_finite(errors):
    assert {n for n, _ in errors} == set(FAMILIES)
    for est, exact in errors.values():
        assert np.all(np.isfinite(est)) and np.all(np.isfinite(exact))


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_cloud_agrees_with_brep_on_the_family(errors, family):
    for (fam, seed), (est, exact) in errors.items():
        if fam != family:
            continue
        for param, (kind, bound) in BOUNDS.items():
            if (fam, seed) in FRAME_FLIPS and param in ("length", "symmetry"):
                continue
            if param == "curvature":
                bound = CURVATURE_BOUND.get(family, bound)
            k = PARAMETER_NAMES.index(param)
            err = abs(est[k] - exact[k]) / (abs(exact[k]) if kind == "rel" else 1.0)
            assert err <= bound, (family, seed, param, est[k], exact[k])
        k = PARAMETER_NAMES.index("local_thickness")
        rel = abs(est[k] - exact[k]) / exact[k]
        assert rel <= LOCAL_BOUND.get(family, LOCAL_DEFAULT), (family, seed, est[k], exact[k])


def test_mean_errors_over_the_families(errors):
    # measured: length 0.3 %, thickness 1.6 %, volume 6.1 %, symmetry 0.025
    # (without the frame flip); the dataset-wide means are in docs/parameters.md
    ok = {key: v for key, v in errors.items() if key not in FRAME_FLIPS}
    for param, bound in (("length", 0.006), ("thickness", 0.03), ("volume", 0.09)):
        est, exact = _col(ok, param)
        assert np.mean(np.abs(est - exact) / exact) <= bound, param
    est, exact = _col(ok, "symmetry")
    assert np.mean(np.abs(est - exact)) <= 0.04


def test_known_frame_flip_is_the_degenerate_axis_rule():
    # if this fails, the frame rule changed: revisit FRAME_FLIPS
    from paramcad.measure import DEFAULT_MEASURE_CONFIG as C
    from paramcad.measure.brep import _gprops, check_solid
    from paramcad.measure.mesh import principal_frame

    part = make_part("radome", 1)
    ev = principal_frame(_gprops(check_solid(part.solid))[2])[0]
    assert (ev[0] - ev[1]) / ev[0] > C.degenerate_axis_tol > (ev[1] - ev[2]) / ev[0]
    pts = sample_solid(part.solid, 2048, 1)[0]
    # the cloud's second moment as measure_points weights it: each point by rho_k^2,
    # rho_k its distance to the cloud_k_moment-th neighbour (the unweighted moment's
    # first gap is 0.214 here, over the tolerance: the rule reads the weighted one)
    from scipy.spatial import cKDTree

    rho = cKDTree(pts).query(pts, k=C.cloud_k_moment + 1)[0][:, C.cloud_k_moment]
    wts = rho**2 / np.sum(rho**2)
    d = pts - wts @ pts
    w = np.linalg.eigvalsh((d * wts[:, None]).T @ d)[::-1]
    assert (w[0] - w[1]) / w[0] < C.degenerate_axis_tol and (w[1] - w[2]) / w[0] < C.degenerate_axis_tol


def test_shallow_closed_housing_is_not_measured_across_its_cavity():
    # like dataset part electronics-0243 (closed 275 x 179 x 23 mm housing, wall
    # 1.78 mm): at 2,048 points (spacing ~10 mm) a 32-point neighbourhood of the
    # top wall reaches the bottom wall, and the two-sheet fit paired the wrong
    # skins. Before the far wall was gated out this box read thickness 16.7 mm,
    # local thickness 20.4 mm, volume 1,207 cm^3 (for 1.8 mm, 208 cm^3);
    # measured now 1.84 mm, 2.76 mm (crease fits of the 20 mm side walls), 212 cm^3.
    import build123d as bd
    import torch

    from paramcad.sampling import sample_surface, tessellate

    torch.set_num_threads(1)
    box = bd.Box(280, 180, 20) - bd.Box(280 - 3.6, 180 - 3.6, 20 - 3.6)
    v, f = tessellate(box)
    pts = sample_surface(v, f, 2048, np.random.default_rng(0))[0]
    m = measure_points(pts)
    assert m.thickness == pytest.approx(1.8, rel=0.05)
    assert m.local_thickness < 2 * 1.8
    assert m.volume == pytest.approx(box.volume / 1000.0, rel=0.08)
