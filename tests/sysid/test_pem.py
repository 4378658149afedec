import numpy as np
import pytest
from scipy.signal import lfilter

from mixtune.sysid import ARMAX, BJ, OE
from mixtune.sysid.pem import stabilize

B = [0, 0.5, 0.3]
F = [1, -1.2, 0.5]
C = [1, 0.6]
D = [1, -0.7]


@pytest.fixture
def data(rng):
    u = rng.standard_normal(400)
    e = rng.standard_normal(400)
    return u, e


def test_oe_recovers_noise_free_system(data):
    u, _ = data
    m = OE(nb=2, nf=2).fit(u, lfilter(B, F, u))
    np.testing.assert_allclose(m.b_, B, atol=1e-6)
    np.testing.assert_allclose(m.f_, F, atol=1e-6)


def test_oe_recovers_noise_free_system_with_delay(data):
    u, _ = data
    b = [0, 0, 0, 0.28261, 0.50666]
    a = [1, -1.41833, 1.58939, -1.31608, 0.88642]
    m = OE(nb=2, nf=4, nk=3).fit(u, lfilter(b, a, u))
    np.testing.assert_allclose(m.b_, b, atol=1e-6)
    np.testing.assert_allclose(m.f_, a, atol=1e-6)


def test_armax_recovers_noise_free_system(data):
    u, e = data
    m = ARMAX(na=2, nb=2, nc=1).fit(u, lfilter(B, F, u))
    np.testing.assert_allclose(m.a_, F, atol=1e-6)
    np.testing.assert_allclose(m.b_, B, atol=1e-6)


def test_bj_recovers_noise_free_system(data):
    u, _ = data
    m = BJ(nb=2, nc=1, nd=1, nf=2).fit(u, lfilter(B, F, u))
    np.testing.assert_allclose(m.b_, B, atol=1e-6)
    np.testing.assert_allclose(m.f_, F, atol=1e-6)


def test_armax_noise_model_is_consistent(rng):
    u, e = rng.standard_normal(4000), rng.standard_normal(4000)
    y = lfilter(B, F, u) + 0.5 * lfilter(C, F, e)
    m = ARMAX(na=2, nb=2, nc=1).fit(u, y)
    sd = np.sqrt(np.diag(m.covariance_))
    theta_true = np.r_[F[1:], B[1:], C[1:]]
    assert np.all(np.abs(m.parameters_ - theta_true) < 5 * sd)
    assert abs(m.noise_variance_ - 0.25) < 0.03


def test_bj_noise_model_is_consistent(rng):
    u, e = rng.standard_normal(4000), rng.standard_normal(4000)
    y = lfilter(B, F, u) + 0.5 * lfilter(C, D, e)
    m = BJ(nb=2, nc=1, nd=1, nf=2).fit(u, y)
    sd = np.sqrt(np.diag(m.covariance_))
    theta_true = np.r_[B[1:], C[1:], D[1:], F[1:]]
    assert np.all(np.abs(m.parameters_ - theta_true) < 5 * sd)
    # residuals of the true model are white with variance 0.25; so must be the fit's
    assert abs(m.noise_variance_ - 0.25) < 0.03


def test_stabilize_reflects_roots():
    p = np.real(np.poly([2.0, 0.5]))
    q = stabilize(p)
    np.testing.assert_allclose(np.sort(np.abs(np.roots(q))), [0.5, 0.5], rtol=1e-6)
    np.testing.assert_array_equal(stabilize([1.0, -0.5]), [1.0, -0.5])


def test_too_short_data_is_refused(rng):
    u = rng.standard_normal(8)
    with pytest.raises(ValueError, match="needs more than"):
        BJ(nb=2, nc=2, nd=2, nf=2).fit(u, u)
