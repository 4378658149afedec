"""The identification inputs: levels, bounds, spectra, and a known system recovered from each."""

import numpy as np
import pytest

from mixtune.errors import MixtuneError
from mixtune.excitation import Excitation
from mixtune.plants import LTIPlant
from mixtune.sysid import ARX


@pytest.mark.parametrize("kind", ["gaussian", "prbs", "multisine"])
def test_every_input_keeps_its_bounds_and_its_seed(kind):
    ex = Excitation(kind, 2.0, low=-1.0, high=1.5)
    u = ex.draw(300, np.random.default_rng(5))
    assert u.shape == (300,) and u.min() >= -1.0 and u.max() <= 1.5
    np.testing.assert_array_equal(u, ex.draw(300, np.random.default_rng(5)))
    assert not np.array_equal(u, ex.draw(300, np.random.default_rng(6)))


def test_the_levels_of_each_input():
    rng = np.random.default_rng(0)
    u = Excitation("gaussian", 0.3).draw(20000, rng)
    assert abs(u.std() - 0.3) < 0.01
    np.testing.assert_array_equal(u[:5], 0.3 * np.random.default_rng(0).standard_normal(20000)[:5])  # the thesis's
    p = Excitation("prbs", 0.7).draw(255, rng)
    assert set(np.round(p, 12)) == {-0.7, 0.7}
    assert abs(p.mean()) < 0.7 * 2 / 255 + 1e-12  # a full m-sequence period: one more high than low
    m = Excitation("multisine", 4.0).draw(200, rng)
    assert abs(np.abs(m).max() - 4.0) < 1e-12
    spec = np.abs(np.fft.rfft(m))[1:100]  # every harmonic of the record, the same power
    np.testing.assert_allclose(spec, spec[0], rtol=1e-6)
    assert np.abs(m).max() / m.std() < 2.5  # Schroeder's phases keep the crest factor low


@pytest.mark.parametrize("kind", ["gaussian", "prbs", "multisine"])
def test_a_known_system_is_recovered_from_each_input(kind):
    plant = LTIPlant([0, 0.5, 0.2], [1, -0.6, 0.1], noise_variance=1e-4, random_state=1)
    u = Excitation(kind, 1.0).draw(400, np.random.default_rng(2))
    est = ARX(na=2, nb=2, nk=1, kernel=None).fit(u, plant.identify(u))
    num, den = est.input_polynomials()
    np.testing.assert_allclose(den, [1, -0.6, 0.1], atol=0.02)
    np.testing.assert_allclose(num, [0, 0.5, 0.2], atol=0.02)


@pytest.mark.parametrize("kw, match", [({"kind": "chirp"}, "not known"), ({"amplitude": 0.0}, "positive"),
                                       ({"low": 0.5}, "operating point"), ({"high": -0.1}, "operating point")])
def test_bad_inputs_are_refused(kw, match):
    with pytest.raises(MixtuneError, match=match):
        Excitation(**kw)
