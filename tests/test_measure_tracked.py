"""``TrackedMeasure``: g(.) with the mirror plane carried from call to call (sampling's ``plane_refresh``).

Oracle: a noisy box cloud (60 x 30 x 4 mm, three mirror planes) moved rigidly between calls;
the tracked plane must score what the full candidate search scores on the moved cloud, and
the five other parameters are computed the same way in both.
"""

import numpy as np
import pytest
import torch
import trimesh

from paramcad.errors import PointCloudError
from paramcad.measure import cloud as cloud_mod
from paramcad.measure.cloud import TrackedMeasure, measure_cloud
from paramcad.sampling import sample_surface

SYM = 3  # PARAMETER_NAMES index of symmetry


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _box_cloud(n: int = 1024, seed: int = 0) -> np.ndarray:
    box = trimesh.creation.box((60.0, 30.0, 4.0))
    rng = np.random.default_rng(seed)
    pts, _, _ = sample_surface(np.asarray(box.vertices), np.asarray(box.faces), n, rng)
    return pts + 0.05 * rng.standard_normal(pts.shape)


def _moved(pts: np.ndarray, deg: float, shift=(2.0, -1.0, 0.5)) -> np.ndarray:
    a = np.deg2rad(deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return pts @ rot.T + np.asarray(shift)


def test_refresh_every_call_is_measure_cloud_values_and_gradient():
    pts = torch.tensor(_box_cloud())
    tm = TrackedMeasure(refresh=1)
    for cloud in (pts, torch.tensor(_moved(pts.numpy(), 5.0))):
        x1 = cloud[None].clone().requires_grad_(True)
        x2 = cloud[None].clone().requires_grad_(True)
        g1, g2 = tm(x1), measure_cloud(x2)
        assert torch.equal(g1, g2)
        (a1,) = torch.autograd.grad(g1.sum(), x1)
        (a2,) = torch.autograd.grad(g2.sum(), x2)
        assert torch.equal(a1, a2)


@pytest.mark.parametrize("deg", [0.0, 6.0, 20.0])
def test_tracked_plane_scores_what_the_search_finds_on_a_moved_cloud(deg):
    """Measured: 0.9903 tracked against 0.9904 searched at 0, 6 and 20 degrees (a plate turned about
    its normal: the plane follows the principal frame; Gauss-Newton alone had reached 0.936 at 6)."""
    pts = _box_cloud()
    tm = TrackedMeasure(refresh=10)
    tm(torch.tensor(pts))
    moved = torch.tensor(_moved(pts, deg))
    got, want = tm(moved), measure_cloud(moved)
    assert abs(float(got[SYM] - want[SYM])) < 2e-3
    mask = torch.arange(6) != SYM
    assert torch.equal(got[mask], want[mask])  # the other five are not touched


def test_full_search_on_the_first_call_every_refresh_calls_and_on_a_new_batch_size(monkeypatch):
    calls = []
    real = cloud_mod._symmetry

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(cloud_mod, "_symmetry", counting)
    pts = _box_cloud(512)
    two = torch.tensor(np.stack([pts, _moved(pts, 2.0)]))
    tm = TrackedMeasure(refresh=3)
    counts = []
    for x in (two, two, two, two, two[:1], two[:1]):
        tm(x)
        counts.append(len(calls))
    # calls 0 and 3 search (2 clouds each), 1, 2 and 5 track, 4 has another batch size
    assert counts == [2, 2, 2, 4, 5, 5]


def test_gradient_flows_through_the_tracked_symmetry():
    pts = _box_cloud()
    tm = TrackedMeasure(refresh=10)
    tm(torch.tensor(pts))
    x = torch.tensor(_moved(pts, 3.0), requires_grad=True)
    (grad,) = torch.autograd.grad(tm(x)[SYM], x)
    assert torch.isfinite(grad).all() and float(grad.abs().max()) > 0.0


@pytest.mark.parametrize("kw", [{"refresh": 0}, {"refresh": 2.5}, {"track_iters": 0}, {"refresh": True}])
def test_bad_settings_are_named(kw):
    with pytest.raises(PointCloudError, match=next(iter(kw))):
        TrackedMeasure(**kw)


def test_bad_clouds_are_rejected_like_measure_cloud():
    tm = TrackedMeasure()
    with pytest.raises(PointCloudError, match="NaN"):
        tm(torch.full((100, 3), float("nan")))
    with pytest.raises(PointCloudError, match="shape"):
        tm(torch.zeros(100, 2))


@pytest.mark.parametrize("which", [("length",), ("length", "thickness"), ("symmetry",), ("volume", "curvature")])
def test_which_computes_the_asked_parameters_as_all_six_do_and_nan_the_rest(which):
    from paramcad.spec.params import PARAMETER_NAMES

    pts = torch.tensor(_moved(_box_cloud(), 4.0))
    asked = torch.tensor([n in which for n in PARAMETER_NAMES])
    x1 = pts.clone().requires_grad_(True)
    x2 = pts.clone().requires_grad_(True)
    part, full = measure_cloud(x1, which=which), measure_cloud(x2)
    assert torch.equal(part[asked], full[asked]) and torch.isnan(part[~asked]).all()
    (a1,) = torch.autograd.grad(part[asked].sum(), x1)
    (a2,) = torch.autograd.grad(full[asked].sum(), x2)
    assert torch.allclose(a1, a2, rtol=1e-12, atol=1e-15)
    tracked = TrackedMeasure(refresh=1, which=which)(pts)
    assert torch.equal(tracked[asked], full[asked].detach())


def test_which_names_unknown_parameters():
    pts = torch.tensor(_box_cloud(256))
    for bad in (("lenght",), ()):
        with pytest.raises(PointCloudError, match="which"):
            measure_cloud(pts, which=bad)
    with pytest.raises(PointCloudError, match="which"):
        TrackedMeasure(which=["mass"])
