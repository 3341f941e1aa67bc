"""Shared fixtures. float64 is on as soon as dejax is imported."""

import numpy as np
import pytest

import dejax


@pytest.fixture(scope="session")
def params():
    return dejax.Params()


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20261215)


def random_q(rng, n):
    """Random configurations inside the working range (well inside Q)."""
    qx = rng.uniform(-0.016, 0.016, n)
    qy = rng.uniform(0.034, 0.041, n)
    al = rng.uniform(-0.45, 0.45, n)
    return np.stack([qx, qy, al], axis=-1)
