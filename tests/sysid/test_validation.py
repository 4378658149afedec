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


@pytest.mark.parametrize("content, match", [
    (b"u,y,u\n1,2,3\n4,5,6\n", "appears twice"),
    (b"u,y\n1,2\n3,4,5\n", "line 3 has 3 field"),
    (b"u,y\n1,2\n3\n", "line 3 has 1 field"),
    (b"u,y\n1,abc\n", "not a number"),
    (b"\xff\xd8\xff\xe0binary", "not UTF-8"),
    (b"", "is empty"),
])
def test_csv_files_that_are_refused(tmp_path, content, match):
    from mixtune.sysid import read_io_csv

    p = tmp_path / "d.csv"
    p.write_bytes(content)
    with pytest.raises(ValueError, match=match):
        read_io_csv(p)


@pytest.mark.parametrize("content", [
    "\ufeffu,y\n1,2\n3,4\n".encode(),            # a UTF-8 byte-order mark (Excel)
    b"u;y\n1;2\n3;4\n",                          # semicolons (a decimal-comma locale)
    "u,y\n1,2\n3,4\n".encode("utf-16"),          # UTF-16 with its BOM
    b"y\tu\n2\t1\n4\t3\n",                       # tabs, columns in another order
])
def test_csv_dialects_that_are_read(tmp_path, content):
    from mixtune.sysid import read_io_csv

    p = tmp_path / "d.csv"
    p.write_bytes(content)
    u, y = read_io_csv(p)
    np.testing.assert_array_equal(u, [1, 3])
    np.testing.assert_array_equal(y, [2, 4])


def test_data_that_cannot_identify_anything_is_refused(rng):
    u = rng.standard_normal(200)
    y = rng.standard_normal(200)
    with pytest.raises(ValueError, match="not persistently exciting of order 10"):
        ARX(na=10, nb=10).fit(np.ones(200), y)
    with pytest.raises(ValueError, match="not persistently exciting"):
        FIR(n=20).fit(np.sin(0.3 * np.arange(200)), y)  # one sinusoid excites order 2 only
    FIR(n=2).fit(np.sin(0.3 * np.arange(200)), y)  # ...which is enough for two taps
    big = u.copy()
    big[50] = 1e150
    with pytest.raises(ValueError, match="overflows"):
        ARX(na=2, nb=2).fit(big, y)
    with pytest.raises(ValueError, match="nk = 500 is not shorter"):
        ARX(na=2, nb=2, nk=500).fit(u, y)


def test_the_tc_boundary_case_reaches_the_likelihood_optimum():
    """tests/sysid/data/tc_boundary.csv (a copy of ../shared/cases: a random 30th-order system, N = 500,
    SNR 10): the search used to stop at beta = 1e-6, lambda = 2.9e12 (log ML -1210.25) where
    lambda ~ 92, beta ~ 0.51 gives -1002.2 with the same noise variance."""
    from pathlib import Path

    from mixtune.sysid import read_io_csv

    u, y = read_io_csv(Path(__file__).parent / "data" / "tc_boundary.csv")
    m = FIR(n=100).fit(u, y)
    assert m.noise_variance_ == pytest.approx(2.955, abs=1e-3)
    assert m.log_marginal_likelihood_ >= -1002.2 and m.warnings_ == []
    assert m.hyperparameters_["beta"] == pytest.approx(0.51, abs=0.02)
    assert m.hyperparameters_["lambda"] == pytest.approx(92, rel=0.05)


def test_a_slow_pole_at_snr_1_reaches_the_grid_optimum():
    """tests/sysid/data/slow_pole.csv: system 22 of `mixtune bench`'s accuracy problem with a pole pair at
    |z| = 0.98, N = 500, SNR 1. The likelihood has an all-noise plateau at small lambda and its best
    ridge at beta ~ 0.995; the search used to refine three plateau points and end 16.7 below the grid."""
    from pathlib import Path

    from mixtune.bench.sysid import grid_gap
    from mixtune.sysid import read_io_csv

    u, y = read_io_csv(Path(__file__).parent / "data" / "slow_pole.csv")
    m = FIR(n=100).fit(u, y)
    assert grid_gap(m, u, y, 100, 30) <= 0.1
    assert m.hyperparameters_["beta"] > 0.98


def test_a_fit_that_ends_on_a_bound_is_flagged(rng):
    u = rng.standard_normal(400)
    one_tap = FIR(n=30).fit(u, np.r_[0.0, u[:-1]] + 0.05 * rng.standard_normal(400))  # g = (1, 0, 0, ...)
    assert one_tap.hyperparameters_["beta"] <= 2e-6
    assert one_tap.warnings_ and "bound" in one_tap.warnings_[0] and one_tap.to_dict()["warnings"] == one_tap.warnings_
    good = FIR(n=30).fit(u, np.convolve(u, 0.8 ** np.arange(30))[:400] + 0.1 * rng.standard_normal(400))
    assert good.warnings_ == [] and good.to_dict()["warnings"] == []
