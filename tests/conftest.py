import numpy as np
import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.register_profile("dev", max_examples=200, deadline=None)
settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(autouse=True)
def _bound_store_of_the_test(tmp_path_factory, monkeypatch):
    """The bounds a test computes (``optimal_bound`` records every converged one) go to a
    folder of that test, never into the user's store, where they would change what later
    commands print."""
    from sdtrack.experiments import bound_store

    folder = tmp_path_factory.mktemp("bounds")
    monkeypatch.setattr(bound_store, "_folder", lambda: folder)
