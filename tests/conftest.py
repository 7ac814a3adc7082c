"""Shared test settings: hypothesis profiles (no deadlines: CAD kernels vary in speed)."""

import os

from hypothesis import HealthCheck, settings

# "default" is derandomised: CI runs the same examples every time (a failure found by a
# random search is then reproducible, not a flaky landing); "thorough" searches at random.
settings.register_profile("default", deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", deadline=None, max_examples=1000,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("PARAMCAD_HYPOTHESIS_PROFILE", "default"))


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A 6-part dataset (2 per category, 256 + 1,024 points), built once per test session."""
    from paramcad.dataset import BuildConfig, build_dataset

    out = tmp_path_factory.mktemp("small_ds")
    manifest = build_dataset(out, BuildConfig(per_category=2, points=256, dense_points=1024, seed=7),
                             workers=1, progress=False)
    return out, manifest


@pytest.fixture
def one_torch_thread():
    """One torch intra-op thread for the test (restored after): the small batched ops of the
    generator and of g(.) ran 5-15x slower with two threads on a shared 2-core machine."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
