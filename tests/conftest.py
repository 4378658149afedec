import numpy as np
import pytest
from scipy.signal import lfilter

PROTO_B = np.array([0, 0, 0, 0.28261, 0.50666])
PROTO_A = np.array([1, -1.41833, 1.58939, -1.31608, 0.88642])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def prototype_data(rng):
    u = rng.standard_normal(200)
    y = lfilter(PROTO_B, PROTO_A, u) + 0.1 * rng.standard_normal(200)
    return u, y
