import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from botorch.models import SingleTaskGP  # noqa: E402

from mixtune import optim  # noqa: E402
from mixtune.optim import fit_seeded, kept_fits  # noqa: E402


def _gp(shift=0.0):
    x = torch.linspace(0, 1, 7, dtype=torch.float64).unsqueeze(-1)
    y = torch.sin(6 * x) + shift
    return SingleTaskGP(x, y, torch.full_like(y, 1e-3), outcome_transform=None)


def _params(model):
    return {k: p.detach().clone() for k, p in model.named_parameters()}


def test_a_kept_fit_is_taken_in_another_process_to_the_last_bit(monkeypatch):
    kept = {}
    with kept_fits(kept):
        first = _gp()
        assert fit_seeded(first) is None
    assert len(kept) == 1
    stored = json.loads(json.dumps(kept))  # what the study's store gives a new process

    def no_fit(model):
        raise AssertionError("a kept fit was fitted again")

    monkeypatch.setattr(optim, "_fit", no_fit)
    with kept_fits(stored):
        again = _gp()
        fit_seeded(again)
    a, b = _params(first), _params(again)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    x = torch.tensor([[0.33]], dtype=torch.float64)
    with torch.no_grad():
        assert torch.equal(first.posterior(x).mean, again.posterior(x).mean)


def test_other_data_or_no_kept_dict_fits_afresh(monkeypatch):
    kept = {}
    with kept_fits(kept):
        fit_seeded(_gp())
    calls = []
    real = optim._fit
    monkeypatch.setattr(optim, "_fit", lambda m: calls.append(1) or real(m))
    with kept_fits(kept):
        fit_seeded(_gp(shift=0.5))  # other targets: another fit
        fit_seeded(_gp())  # the kept one
    fit_seeded(_gp())  # outside kept_fits nothing is looked up
    assert len(calls) == 2 and len(kept) == 2
    shifted = _gp(shift=0.5)
    fit_seeded(shifted)
    with kept_fits(kept):
        same = _gp(shift=0.5)
        fit_seeded(same)
    assert all(torch.equal(p, q) for p, q in zip(shifted.parameters(), same.parameters()))


def test_a_damaged_kept_entry_is_refitted():
    kept = {}
    with kept_fits(kept):
        ref = _gp()
        fit_seeded(ref)
    key = next(iter(kept))
    kept[key] = {"parameters": {"no such parameter": [1.0]}}
    with kept_fits(kept):
        again = _gp()
        fit_seeded(again)
    assert all(torch.equal(p, q) for p, q in zip(ref.parameters(), again.parameters()))
    assert np.isfinite(kept[key]["parameters"]["covar_module.raw_lengthscale"]).all()
