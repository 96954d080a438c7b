"""Property-based fuzzing of the command line's parsers (comma lists, JSON matrices, counts, ranges).

Whatever the text, a parser returns finite numbers of the documented shape or raises a `PbcError`
(never another exception); valid lists and matrices round-trip.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pbctune._errors import PbcError
from pbctune._util._parse import parse_count, parse_gain, parse_positive, parse_range, parse_vector

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite = st.floats(allow_nan=False, allow_infinity=False, width=64, min_value=-1e12, max_value=1e12)
anything = st.floats(allow_nan=True, allow_infinity=True)
junk = st.text(alphabet=st.sampled_from(list("0123456789.,-+e[] naifNI:x\t")), max_size=30)


def comma_list(values):
    return ",".join(repr(float(v)) for v in values)


@st.composite
def json_matrices(draw, n=None):
    n = draw(st.integers(1, 4)) if n is None else n
    rows = draw(st.lists(st.lists(finite, min_size=n, max_size=n), min_size=n, max_size=n))
    return n, rows


@SETTINGS
@given(st.lists(finite, min_size=1, max_size=7))
def test_comma_lists_round_trip(values):
    n = len(values)
    assert parse_vector(comma_list(values), n, "--q-star") == pytest.approx(values)
    assert parse_vector(json.dumps(values), n, "--q-star") == pytest.approx(values)
    np.testing.assert_allclose(np.diag(parse_gain(comma_list(values), n, "--kp")), values)


@SETTINGS
@given(st.lists(finite, min_size=1, max_size=7), st.integers(1, 7))
def test_comma_list_of_the_wrong_length_is_refused(values, n):
    if len(values) == n:
        return
    with pytest.raises(PbcError, match="--q-star"):
        parse_vector(comma_list(values), n, "--q-star")


@SETTINGS
@given(json_matrices())
def test_json_matrices_round_trip(nm):
    n, rows = nm
    np.testing.assert_array_equal(parse_gain(json.dumps(rows), n, "--kp"), np.array(rows))


@SETTINGS
@given(st.lists(st.lists(anything, max_size=4), max_size=4), st.integers(1, 4))
def test_any_json_nesting_gives_a_matrix_or_a_pbc_error(rows, n):
    text = json.dumps(rows)  # NaN and Infinity included: JSON extensions json.loads accepts
    try:
        K = parse_gain(text, n, "--kp")
    except PbcError as exc:
        assert "--kp" in str(exc)
        return
    assert K.shape == (n, n) and np.all(np.isfinite(K))


@SETTINGS
@given(junk, st.integers(1, 4))
def test_junk_text_gives_numbers_or_a_pbc_error(text, n):
    for parse, what in ((parse_vector, "--q-star"), (parse_gain, "--kp")):
        try:
            out = parse(text, n, what)
        except PbcError as exc:
            assert what in str(exc)
            continue
        assert np.all(np.isfinite(out))


@SETTINGS
@given(junk)
def test_scalars_and_ranges_give_values_or_a_pbc_error(text):
    for fn in (
        lambda t: parse_positive(t, "--t"),
        lambda t: parse_count(t, "--samples"),
        lambda t: parse_range(t, what="--range"),
    ):
        try:
            v = fn(text)
        except PbcError:
            continue
        vals = np.atleast_1d(np.asarray(v, dtype=float))
        assert np.all(np.isfinite(vals))
    try:
        assert parse_count(text, "--samples") >= 1
    except PbcError:
        pass
    try:
        assert parse_positive(text, "--t") > 0
    except PbcError:
        pass


@SETTINGS
@given(st.floats(allow_nan=True, allow_infinity=True))
def test_cli_radius_type_refuses_what_is_not_positive(v):
    import argparse

    from pbctune.cli._options import positive_float

    conv = positive_float("--q-radius", "rad")
    if np.isfinite(v) and v > 0:
        assert conv(repr(v)) == v
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            conv(repr(v))
