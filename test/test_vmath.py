"""The branch-free exp, expm1 and log against libm, ulp by ulp.

The reference is Python's ``math`` module, which calls the C library (glibc's functions are
within 1 ulp and mostly correctly rounded). numpy is not the reference: on AVX-512 machines
its ``exp`` and ``log`` are its own SIMD versions, with errors of their own.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.kernels.vmath import exp_array, expm1_array, log_array

CAP = 2 ** 61      # ulp distances are capped here (opposite signs, infinities)


def ulps(a, b):
    """Distance in units in the last place (0 for equal values, NaN pairs and ±0)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)

    def key(v):     # bit patterns onto a line on which neighbouring floats differ by one
        i = v.view(np.int64)
        return np.where(i < 0, np.int64(-2 ** 63) - i, i)

    ka, kb = key(a), key(b)
    same_side = (ka >= 0) == (kb >= 0)
    far = np.minimum(np.abs(ka), CAP) + np.minimum(np.abs(kb), CAP)
    d = np.where(same_side, np.abs(np.where(same_side, ka - kb, 0)), far)
    return np.where(np.isnan(a) & np.isnan(b), 0, d)


def libm(name):
    """``math.<name>`` over an array, with numpy's answers where ``math`` raises."""
    f = getattr(math, name)

    def one(v):
        try:
            return f(v)
        except OverflowError:
            return math.inf
        except ValueError:          # log of 0 or of a negative number
            return -math.inf if v == 0 else math.nan

    return lambda x: np.array([one(float(v)) for v in np.ravel(x)]).reshape(np.shape(x))


def apply(f, x):
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty_like(x)
    f(x, out)
    return out


RNG = np.random.default_rng(20261217)
CASES = {"exp": (exp_array, libm("exp"), 1), "expm1": (expm1_array, libm("expm1"), 2),
         "log": (log_array, libm("log"), 1)}
LN2_HALF = math.log(2.0) / 2


def test_ulps_counts_neighbours():
    x = np.array([1.0, -1.0, 0.0, 1e-310, 1e300])
    np.testing.assert_array_equal(ulps(x, np.nextafter(x, np.inf)), [1, 1, 1, 1, 1])
    np.testing.assert_array_equal(ulps(x, np.nextafter(np.nextafter(x, -np.inf), -np.inf)),
                                  [2, 2, 2, 2, 2])
    assert ulps([0.0], [-0.0])[0] == 0
    assert ulps([np.nextafter(0.0, 1.0)], [np.nextafter(0.0, -1.0)])[0] == 2
    assert ulps([1.0], [-1.0])[0] >= 2 ** 62
    assert ulps([np.nan], [np.nan])[0] == 0


def test_libm_reference_is_math():
    assert libm("exp")(np.array([1000.0]))[0] == math.inf
    assert libm("log")(np.array([0.0]))[0] == -math.inf
    assert math.isnan(libm("log")(np.array([-1.0]))[0])


def check_range(name, x, bound):
    f, ref, _ = CASES[name]
    got, want = apply(f, x), ref(x)
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    d = ulps(got, want)
    assert d.max() <= bound, (x[np.argmax(d)], got[np.argmax(d)], want[np.argmax(d)])
    return d


@pytest.mark.parametrize("lo, hi, n", [(-LN2_HALF, LN2_HALF, 300_000), (-5, 5, 300_000),
                                       (-60, 60, 300_000), (-745, 709.7, 1_500_000)])
def test_exp_within_one_ulp(lo, hi, n):
    # a polynomial coefficient 1.5 times too large puts about 1 in 100,000 of the last range
    # at 2 ulp: enough samples to see it
    d = check_range("exp", RNG.uniform(lo, hi, n), 1)
    assert (d == 0).mean() > 0.85            # mostly the same number, not merely close


def test_expm1_within_one_ulp_below_half_ln2_and_two_beyond():
    x = RNG.uniform(-LN2_HALF, LN2_HALF, 300_000) * 0.999
    check_range("expm1", x, 1)
    for lo, hi in [(LN2_HALF, 0.5), (-5, 5), (-60, 60), (-40, 709.7)]:
        d = check_range("expm1", RNG.uniform(lo, hi, 100_000), 2)
        assert (d == 0).mean() > 0.5


@pytest.mark.parametrize("lo, hi", [(-1, 1), (-300, 300), (-323, -308)])
def test_log_within_one_ulp(lo, hi):
    d = check_range("log", 10.0 ** RNG.uniform(lo, hi, 100_000), 1)
    assert (d == 0).mean() > 0.85


def test_log_near_its_switch_points():
    # the fold at sqrt(2) and the neighbourhoods of 1, 1/2 and 2, ulp by ulp
    for c in (1.0, math.sqrt(2.0), math.sqrt(0.5), 0.5, 2.0):
        x = c + np.arange(-3000, 3001) * np.spacing(c)
        check_range("log", x, 1)


def test_exp_near_overflow_and_underflow():
    for c in (709.782712893384, -745.1332191019411, -708.3964185322641):
        check_range("exp", c + np.arange(-3000, 3001) * np.spacing(c), 1)


def test_expm1_keeps_relative_accuracy_for_tiny_arguments():
    x = 10.0 ** RNG.uniform(-300, -1, 100_000) * RNG.choice([-1.0, 1.0], 100_000)
    check_range("expm1", x, 1)
    # exp(x) - 1 would lose it all: the test above would catch a shortcut through exp
    x = np.array([1e-12])
    assert apply(expm1_array, x)[0] != apply(exp_array, x)[0] - 1.0


SPECIAL = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 1e-310, -1e-310, 5e-324, 1.0, -1.0,
                    709.78, 709.79, 710.0, -708.5, -745.1, -745.2, -800.0, 1e300, -1e300,
                    2.0, 0.5, 1.4142135623730951, 0.7071067811865476, -40.0, -41.0])


@pytest.mark.parametrize("name", ["exp", "expm1", "log"])
def test_special_values_as_libm(name):
    f, ref, bound = CASES[name]
    with np.errstate(all="ignore"):
        want = getattr(np, name)(SPECIAL)        # numpy's, for inf and nan
    got = apply(f, SPECIAL)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
    fin = np.isfinite(want)
    assert ulps(got[fin], ref(SPECIAL[fin])).max() <= bound
    # the sign of zeros and infinities too (expm1(-0.0) is -0.0, log(0) is -inf)
    exact = fin & (want == 0) | np.isinf(want)
    np.testing.assert_array_equal(np.signbit(got[exact]), np.signbit(want[exact]))


def test_exact_values():
    assert apply(exp_array, np.array([0.0]))[0] == 1.0
    assert apply(log_array, np.array([1.0]))[0] == 0.0
    assert apply(expm1_array, np.array([-50.0]))[0] == -1.0
    powers = np.array([2.0 ** k for k in range(-1074, 1024, 7)])
    assert ulps(apply(log_array, powers), libm("log")(powers)).max() <= 1


floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=400, deadline=None)
@given(st.lists(floats, min_size=1, max_size=16))
def test_any_float_within_bounds(xs):
    x = np.array(xs)
    for name, (f, ref, bound) in CASES.items():
        want = ref(x)
        got = apply(f, x)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(want), err_msg=name)
        np.testing.assert_array_equal(np.isinf(got), np.isinf(want), err_msg=name)
        fin = np.isfinite(want)
        np.testing.assert_array_equal(got[~fin], want[~fin], err_msg=name)
        assert ulps(got[fin], want[fin]).max(initial=0) <= bound, (name, x)
