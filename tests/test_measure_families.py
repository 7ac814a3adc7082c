"""The point-cloud g(.) at 2,048 points against the exact B-Rep value on every family.

Tolerances come from the agreement table in docs/parameters.md (1,200 parts):
length, thickness and symmetry agree closely; curvature, volume and local
thickness carry the known biases documented there, and are held to those.
"""

import numpy as np
import pytest

from generators import FAMILIES
from paramcad.measure import measure_points
from paramcad.parts import make_part
from paramcad.sampling import sample_solid
from paramcad.spec import PARAMETER_NAMES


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
    est = np.array([e[0][k] for e in errors.values()])
    exact = np.array([e[1][k] for e in errors.values()])
    return est, exact


def test_every_family_is_measured_finite(errors):
    assert {n for n, _ in errors} == set(FAMILIES)
    for est, exact in errors.values():
        assert np.all(np.isfinite(est)) and np.all(np.isfinite(exact))


def test_length_and_thickness_agree_on_every_part(errors):
    for param, worst in (("length", 0.15), ("thickness", 0.30)):
        est, exact = _col(errors, param)
        rel = np.abs(est - exact) / exact
        assert np.median(rel) <= 0.02 if param == "length" else np.median(rel) <= 0.05, (param, rel)
        assert rel.max() <= worst, (param, rel)


def test_symmetry_agrees_in_the_median(errors):
    est, exact = _col(errors, "symmetry")
    assert np.median(np.abs(est - exact)) <= 0.05


def test_biased_parameters_stay_within_their_documented_errors(errors):
    est, exact = _col(errors, "curvature")
    assert np.median(np.abs(est - exact)) <= 0.03  # mm^-1: small fillets are below the 2,048-point spacing
    for param, median_rel in (("volume", 0.25), ("local_thickness", 0.15)):
        est, exact = _col(errors, param)
        assert np.median(np.abs(est - exact) / exact) <= median_rel, param
