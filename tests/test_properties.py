"""Property-based tests (hypothesis): the CSV reader and the budget ledger."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixtune.costs import ReturnSpec
from mixtune.errors import MixtuneError
from mixtune.plants import BudgetedPlant, make_plant
from mixtune.policies import ThesisIntegrator
from mixtune.sysid import read_io_csv

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(raw=st.one_of(st.binary(max_size=300),
                     st.text(alphabet="uy,;\t\n .-+e0123456789naif\ufeff", max_size=200).map(str.encode)))
def test_random_bytes_never_crash_the_reader(tmp_path_factory, raw):
    p = tmp_path_factory.mktemp("csv") / "data.csv"
    p.write_bytes(raw)
    try:
        u, y = read_io_csv(p)
    except MixtuneError:
        return  # a clear refusal
    assert u.shape == y.shape and u.ndim == 1 and u.size >= 1


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@SETTINGS
@given(data=st.lists(st.tuples(finite, finite), min_size=1, max_size=40), delim=st.sampled_from([",", ";", "\t"]),
       bom=st.booleans())
def test_every_accepted_file_round_trips_its_numbers(tmp_path_factory, data, delim, bom):
    p = tmp_path_factory.mktemp("csv") / "data.csv"
    text = f"u{delim}y\n" + "\n".join(f"{a!r}{delim}{b!r}" for a, b in data) + "\n"
    p.write_bytes(("\ufeff" if bom else "").encode() + text.encode())
    u, y = read_io_csv(p)
    np.testing.assert_array_equal(u, [a for a, _ in data])
    np.testing.assert_array_equal(y, [b for _, b in data])


call = st.one_of(
    st.tuples(st.just("identify"), st.integers(min_value=1, max_value=120)),
    st.tuples(st.just("query"), st.floats(min_value=0.0, max_value=0.3)),
    st.tuples(st.just("bad-theta"), st.just(0)),
    st.tuples(st.just("nan-input"), st.integers(min_value=1, max_value=10)),
)


@settings(max_examples=60, deadline=None)
@given(n_total=st.integers(min_value=0, max_value=400), calls=st.lists(call, max_size=12))
def test_no_sequence_of_calls_overspends_or_loses_a_record(n_total, calls):
    oracle = BudgetedPlant(make_plant("prototype", random_state=0), n_total)
    spec, pol = ReturnSpec(), ThesisIntegrator()
    ok = []
    for kind, arg in calls:
        try:
            if kind == "identify":
                oracle.identify(np.ones(arg))
                ok.append(arg)
            elif kind == "query":
                oracle.query(pol, arg, spec)
                ok.append(spec.L)
            elif kind == "bad-theta":
                oracle.query(pol, [0.1, 0.2], spec)
            else:
                oracle.identify(np.r_[np.ones(arg), np.nan])
        except MixtuneError:
            pass
        assert oracle.used <= n_total and oracle.remaining >= 0
    assert [r.samples for r in oracle.records] == ok and oracle.used == sum(ok)
