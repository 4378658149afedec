"""Several identification records, each run from rest."""

import numpy as np
import pytest

from mixtune.errors import MixtuneError
from mixtune.plants import PROTOTYPE_A, PROTOTYPE_B, LTIPlant
from mixtune.sysid import ARX, OE


def test_records_from_rest_are_fitted_exactly_where_concatenation_is_not():
    """Noise-free records of an ARX plant: stacked regressors recover it exactly; gluing the
    records into one signal puts the second record's start after the first one's end."""
    rng = np.random.default_rng(0)
    plant = LTIPlant(PROTOTYPE_B, PROTOTYPE_A, 0.0)
    us = [rng.standard_normal(60), rng.standard_normal(80)]
    ys = [plant.identify(u) for u in us]
    two = ARX(na=4, nb=4, nk=1).fit(us, ys)
    np.testing.assert_allclose(two.a_, PROTOTYPE_A, atol=1e-8)
    np.testing.assert_allclose(two.b_[1:], PROTOTYPE_B[1:], atol=1e-8)
    assert two.n_samples_ == 140 and two.output_noise_variance_ < 1e-12
    glued = ARX(na=4, nb=4, nk=1).fit(np.concatenate(us), np.concatenate(ys))
    assert np.max(np.abs(glued.a_ - PROTOTYPE_A)) > 1e-3
    # one record in a list is that record
    one = ARX(na=4, nb=4, nk=1, kernel="tc").fit(us[:1], ys[:1])
    np.testing.assert_allclose(one.parameters_, ARX(na=4, nb=4, nk=1, kernel="tc").fit(us[0], ys[0]).parameters_)
    with pytest.raises(MixtuneError, match="fits one record"):
        OE(nb=2, nf=2, nk=1).fit(us, ys)
