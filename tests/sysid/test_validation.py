import numpy as np
import pytest

from mixtune.sysid import ARX, FIR, OE, make_estimator


@pytest.mark.parametrize(
    "u, y, match",
    [
        ([1.0, np.nan, 2.0] * 20, [0.0] * 60, "NaN/inf"),
        ([1.0] * 60, [0.0, np.inf] * 30, "NaN/inf"),
        ([1.0] * 60, [0.0] * 59, "60 samples but `y` has 59"),
        ([], [], "empty"),
        (np.ones((3, 3)), np.ones((3, 3)), "1-D"),
    ],
)
def test_bad_signals(u, y, match):
    with pytest.raises(ValueError, match=match):
        FIR(n=5).fit(u, y)


def test_orders_too_large_for_least_squares(rng):
    u = rng.standard_normal(30)
    with pytest.raises(ValueError, match="lower the orders"):
        ARX(na=20, nb=20, kernel=None).fit(u, u)


def test_negative_order_and_hyperparameters(rng):
    u = rng.standard_normal(50)
    with pytest.raises(ValueError, match="na"):
        ARX(na=-1).fit(u, u)
    with pytest.raises(ValueError, match="lambda"):
        FIR(n=5, hyperparameters={"lambda": -1.0, "beta": 0.5}).fit(u, u)
    with pytest.raises(ValueError, match="beta"):
        FIR(n=5, hyperparameters={"lambda": 1.0, "beta": 1.5}).fit(u, u)
    with pytest.raises(ValueError, match="noise_variance"):
        FIR(n=5, noise_variance=0.0).fit(u, u)


def test_unknown_model_or_kernel(rng):
    with pytest.raises(ValueError, match="unknown model"):
        make_estimator("narx")
    with pytest.raises(ValueError, match="unknown kernel"):
        FIR(kernel="gauss").fit(rng.standard_normal(50), rng.standard_normal(50))
    with pytest.raises(ValueError, match="FIR and ARX only"):
        make_estimator("oe", kernel="tc")
    with pytest.raises(ValueError, match="no order"):
        make_estimator("oe", na=2)


def test_kernel_fit_with_fewer_samples_than_taps_needs_a_noise_variance(rng):
    u = rng.standard_normal(30)
    with pytest.raises(ValueError, match="noise_variance='ml'"):
        FIR(n=50).fit(u, u)
    m = FIR(n=50, noise_variance="ml").fit(u, np.convolve(u, [0, 1])[:30] + 0.1 * rng.standard_normal(30))
    assert m.parameters_.shape == (50,)
    assert np.all(np.isfinite(m.covariance_))
    assert isinstance(OE().get_params(), dict)
