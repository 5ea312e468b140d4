import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(20240616)


def random_states(rng, n):
    """Plant states spread over a few metres, all headings, moderate wheel speeds."""
    return np.column_stack([
        rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-np.pi, np.pi, n),
        rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)])
