"""Actuator limits and other input nonlinearities found from identification data by the marginal likelihood."""

import numpy as np
import pytest

from mixtune.errors import MixtuneError
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, Cubic, DeadZone, HammersteinPlant, LTIPlant, Saturation
from mixtune.sysid import ARX, find_input_nonlinearity, find_input_saturation, nonlinearity_p

NOISE = 0.01


def _record(actuator, n, std, seed):
    rng = np.random.default_rng(seed)
    plant = (LTIPlant(PROTOTYPE_B, PROTOTYPE_A, NOISE, rng) if actuator is None
             else HammersteinPlant(PROTOTYPE_B, PROTOTYPE_A, actuator, NOISE, rng))
    u = std * rng.standard_normal(n)
    return u, plant.identify(u)


def test_the_limits_of_a_saturating_actuator_are_found():
    u, y = _record(Saturation(-0.3, 0.3), 400, 0.3, 0)
    found = find_input_saturation(ARX(na=10, nb=10, nk=1, kernel="tc"), u, y)
    assert found.limits is not None and found.log_evidence_gain > 10
    np.testing.assert_allclose(found.limits, (-0.3, 0.3), atol=0.05)
    # the model behind the found limits reproduces the data; the linear one does not
    lin = ARX(na=10, nb=10, nk=1, kernel="tc").fit(u, y)
    clipped = ARX(na=10, nb=10, nk=1, kernel="tc").fit(np.clip(u, *found.limits), y)
    assert clipped.output_noise_variance_ < 0.5 * lin.output_noise_variance_
    # the search hands back that fit: its evidence is the linear model's plus the gain
    np.testing.assert_allclose(found.estimator.parameters_, clipped.parameters_, rtol=1e-10)
    assert found.estimator.log_marginal_likelihood_ == pytest.approx(lin.log_marginal_likelihood_
                                                                     + found.log_evidence_gain)


def test_a_one_sided_limit_leaves_the_other_side_open():
    u, y = _record(Saturation(-np.inf, 0.2), 400, 0.3, 1)
    found = find_input_saturation(ARX(na=10, nb=10, nk=1, kernel="tc"), u, [y][0])
    low, high = found.limits
    assert high == pytest.approx(0.2, abs=0.05) and (low == -np.inf or low < u.min() + 0.1)


def test_a_linear_plant_keeps_the_linear_model():
    for seed in range(3):
        u, y = _record(None, 400, 1.0, seed)
        found = find_input_saturation(ARX(na=10, nb=10, nk=1, kernel="tc"), u, y)
        assert found.limits is None and found.log_evidence_gain < 3
        assert len(found.tried) >= 30  # both sides scanned


def test_records_and_bad_arguments():
    u, y = _record(Saturation(-0.3, 0.3), 200, 0.3, 2)
    two = find_input_saturation(ARX(na=10, nb=10, nk=1, kernel="tc"), [u[:100], u[100:]], [y[:100], y[100:]])
    assert two.limits is not None
    with pytest.raises(MixtuneError, match="has no marginal likelihood; use a kernel-based FIR or ARX"):
        find_input_saturation(ARX(na=2, nb=2, nk=1, kernel=None), u, y)
    with pytest.raises(MixtuneError, match="threshold=-1 must be >= 0"):
        find_input_saturation(ARX(na=2, nb=2, nk=1, kernel="tc"), u, y, threshold=-1)
    with pytest.raises(MixtuneError, match="at least one record"):
        find_input_saturation(ARX(na=2, nb=2, nk=1, kernel="tc"), [], [])


def test_an_actuator_may_have_one_open_side_but_not_none():
    assert Saturation(-np.inf, 0.5)(np.array([-9.0, 9.0])).tolist() == [-9.0, 0.5]
    with pytest.raises(MixtuneError, match=r"must have low < high"):
        Saturation(0.5, 0.5)
    with pytest.raises(MixtuneError, match=r"must have low < high"):
        Saturation(np.inf, np.inf)


@pytest.mark.parametrize("actuator, close", [
    (Cubic(0.5), lambda f: isinstance(f, Cubic) and f.a == pytest.approx(0.5, rel=0.1)),
    (DeadZone(0.2), lambda f: isinstance(f, DeadZone) and f.width == pytest.approx(0.2, abs=0.03)),
    (Saturation(-0.5, 0.5), lambda f: isinstance(f, Saturation) and np.allclose((f.low, f.high), (-0.5, 0.5), atol=0.1)),
])
def test_the_shape_of_an_input_nonlinearity_is_found_by_the_evidence(actuator, close):
    """Behind a cubic, a dead zone or limits, each shape's best fit is compared by the marginal
    likelihood of the same outputs: the plant's own shape wins, its parameter close to the plant's,
    and the model behind it leaves the noise for residual where the linear one does not."""
    u, y = _record(actuator, 150, 1.0, 0)
    found = find_input_nonlinearity(ARX(na=10, nb=10, nk=1, kernel="tc"), u, y)
    assert close(found.actuator), found.actuator
    assert found.log_evidence_gain > 20 and set(found.tried) >= {"dead-zone", "cubic"}
    assert found.limits == ((found.actuator.low, found.actuator.high) if isinstance(actuator, Saturation) else None)
    linear = ARX(na=10, nb=10, nk=1, kernel="tc").fit(u, y)
    assert found.estimator.output_noise_variance_ < 0.5 * linear.output_noise_variance_
    assert found.estimator.log_marginal_likelihood_ == pytest.approx(linear.log_marginal_likelihood_
                                                                     + found.log_evidence_gain)


def test_a_linear_plant_keeps_the_linear_model_among_all_the_shapes():
    for seed in range(3):
        u, y = _record(None, 150, 1.0, seed)
        found = find_input_nonlinearity(ARX(na=10, nb=10, nk=1, kernel="tc"), u, y)
        assert found.actuator is None and found.limits is None and found.log_evidence_gain < 3
    with pytest.raises(MixtuneError, match="threshold=-1 must be >= 0"):
        find_input_nonlinearity(ARX(na=2, nb=2, nk=1, kernel="tc"), u, y, threshold=-1)


def test_the_residual_test_sees_a_cubic_and_holds_its_level_on_a_linear_plant():
    """:func:`nonlinearity_p`: behind a cubic the linear model's residual depends on the cubes of past
    inputs (p far below any level); on a linear plant the p-values spread over (0, 1), about a fifth
    of them under 0.2."""
    est = ARX(na=10, nb=10, nk=1, kernel="tc")
    u, y = _record(Cubic(0.3), 150, 1.0, 0)
    assert nonlinearity_p(est.fit(u, y), u, y) < 1e-6
    ps = []
    for seed in range(20):
        u, y = _record(None, 150, 1.0, seed)
        ps.append(nonlinearity_p(ARX(na=10, nb=10, nk=1, kernel="tc").fit(u, y), u, y))
    assert 0 < np.mean(np.array(ps) < 0.2) <= 0.4 and 0.3 < np.median(ps) < 0.7
    fitted = est.fit(u, y)
    assert nonlinearity_p(fitted, u[:12], y[:12]) == 1.0  # too short for the regressions
