"""The branch-free exp, expm1 and log against libm (numpy's ufuncs call it), ulp by ulp."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.vmath import exp_array, expm1_array, log_array


def ulps(a, b):
    """Distance in units in the last place (0 for equal values, NaN pairs and ±0)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    ia = a.view(np.int64).astype(object)
    ib = b.view(np.int64).astype(object)
    # map the bit patterns onto a line on which neighbouring floats differ by one
    ia = np.array([-(v & 0x7FFFFFFFFFFFFFFF) if v < 0 else v for v in ia])
    ib = np.array([-(v & 0x7FFFFFFFFFFFFFFF) if v < 0 else v for v in ib])
    d = np.abs(ia - ib)
    both_nan = np.isnan(a) & np.isnan(b)
    return np.where(both_nan, 0, d).astype(float)


def apply(f, x):
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty_like(x)
    f(x, out)
    return out


RNG = np.random.default_rng(20261217)
CASES = {
    "exp": (exp_array, np.exp, 1),
    "expm1": (expm1_array, np.expm1, 2),
    "log": (log_array, np.log, 1),
}


def test_ulps_counts_neighbours():
    x = np.array([1.0, -1.0, 0.0, 1e-310])
    np.testing.assert_array_equal(ulps(x, np.nextafter(x, np.inf)), [1, 1, 1, 1])
    assert ulps([0.0], [-0.0])[0] == 0
    assert ulps([np.nextafter(0.0, 1.0)], [np.nextafter(0.0, -1.0)])[0] == 2


@pytest.mark.parametrize("lo, hi", [(-0.4, 0.4), (-5, 5), (-60, 60), (-745, 709.7)])
@pytest.mark.parametrize("name", ["exp", "expm1"])
def test_exp_family_within_ulps_of_libm(name, lo, hi):
    f, ref, bound = CASES[name]
    x = RNG.uniform(lo, hi, 20000)
    d = ulps(apply(f, x), ref(x))
    assert d.max() <= bound, x[np.argmax(d)]
    assert (d == 0).mean() > 0.85            # mostly the same number, not merely close


@pytest.mark.parametrize("scale", [(-1, 1), (-300, 300), (-323, -308)])
def test_log_within_one_ulp_of_libm(scale):
    x = 10.0 ** RNG.uniform(*scale, 20000)
    d = ulps(apply(log_array, x), np.log(x))
    assert d.max() <= 1, x[np.argmax(d)]


def test_expm1_keeps_relative_accuracy_for_tiny_arguments():
    x = 10.0 ** RNG.uniform(-300, -1, 20000) * RNG.choice([-1.0, 1.0], 20000)
    assert ulps(apply(expm1_array, x), np.expm1(x)).max() <= 1
    # exp(x) - 1 would lose it all: the test above would catch a shortcut through exp
    x = np.array([1e-12])
    assert apply(expm1_array, x)[0] != apply(exp_array, x)[0] - 1.0


SPECIAL = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-310, -1e-310, 5e-324, 1.0, -1.0,
                    709.78, 709.79, 710.0, -708.5, -745.1, -745.2, -800.0, 1e300, -1e300,
                    2.0, 0.5, 1.4142135623730951, 0.7071067811865476])


@pytest.mark.parametrize("name", ["exp", "expm1", "log"])
def test_special_values_as_libm(name):
    f, ref, bound = CASES[name]
    with np.errstate(all="ignore"):
        want = ref(SPECIAL)
    got = apply(f, SPECIAL)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    assert ulps(got[fin], want[fin]).max() <= bound
    # the sign of zeros and infinities too (expm1(-0.0) is -0.0, log(0) is -inf)
    exact = fin & (want == 0) | np.isinf(want)
    np.testing.assert_array_equal(np.signbit(got[exact]), np.signbit(want[exact]))


def test_exact_values():
    assert apply(exp_array, np.array([0.0]))[0] == 1.0
    assert apply(log_array, np.array([1.0]))[0] == 0.0
    powers = np.array([2.0 ** k for k in range(-1074, 1024, 7)])
    assert ulps(apply(log_array, powers), np.log(powers)).max() <= 1
    assert abs(apply(log_array, np.array([2.0 ** 700]))[0] - 700 * math.log(2.0)) < 1e-12


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=400, deadline=None)
@given(st.lists(floats, min_size=1, max_size=16))
def test_any_float_within_two_ulps(xs):
    x = np.array(xs)
    for name, (f, ref, bound) in CASES.items():
        with np.errstate(all="ignore"):
            want = ref(x)
        got = apply(f, x)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=name)
        fin = np.isfinite(want)
        np.testing.assert_array_equal(got[~fin], want[~fin], err_msg=name)
        assert ulps(got[fin], want[fin]).max(initial=0) <= bound, (name, x)
