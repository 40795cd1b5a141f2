"""The replanner's counter-based normal stream (kernels/counter_normals.py)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from stl_pi2_ros.core.streams import replan_rng
from stl_pi2_ros.kernels.counter_normals import (FI, KI, WI, ZIG_R, ZIG_V, CounterNormals,
                                                 _splitmix_py, reference_normals, second_key,
                                                 splitmix)


def test_splitmix_matches_the_published_generator():
    # SplitMix64 seeded with 0: its first outputs (Vigna's splitmix64.c, state += GAMMA first),
    # i.e. the hash of counters 1, 2, 3 under key 0
    assert [_splitmix_py(0, c) for c in (1, 2, 3)] == [
        0xE220A8397B1DCDAF, 0x6E789E6AA1B965F4, 0x06C45D188009454F]


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2 ** 64 - 1), st.integers(0, 2 ** 63 - 1))
def test_the_compiled_hash_is_the_python_one(key, c):
    assert int(splitmix(np.uint64(key), np.uint64(c))) == _splitmix_py(key, c)
    assert int(second_key(key)) == _splitmix_py(key ^ 0xD1B54A32D192ED03, 0)


def test_tables_have_equal_areas():
    x = WI * 2.0 ** 52                           # layer edges x_i (x_255 = r)
    f = np.exp(-0.5 * x * x)
    assert np.allclose(FI[1:], f[1:], rtol=1e-15, atol=0)
    assert x[255] == ZIG_R and np.all(np.diff(x[1:]) > 0)
    # layer i + 1: width x_{i+1}, height f(x_i) - f(x_{i+1}); every one has the area v
    areas = x[2:] * (FI[1:-1] - FI[2:])
    assert np.allclose(areas, ZIG_V, rtol=1e-9)
    # the base strip: the rectangle r f(r) plus the tail beyond r
    base = ZIG_R * math.exp(-0.5 * ZIG_R ** 2) + math.sqrt(math.pi / 2) * math.erfc(
        ZIG_R / math.sqrt(2))
    assert base == pytest.approx(ZIG_V, rel=1e-9)
    # ki[i + 1] = 2^52 x_i / x_{i+1}: below it a point of layer i + 1 is under the curve
    assert np.all(np.abs(KI[2:].astype(float) - 2.0 ** 52 * x[1:-1] / x[2:]) <= 1.0)
    assert KI[1] == 0 and KI[0] == int(ZIG_R / x[0] * 2 ** 52)


@pytest.mark.parametrize("key, start", [(7, 0), (2 ** 64 - 1, 10 ** 9)])
def test_kernel_equals_the_plain_python_reference(key, start):
    a = CounterNormals(key, start).standard_normal(20_000)
    b = np.array(reference_normals(key, start, 20_000))
    assert np.array_equal(a, b)
    # the rejection paths were taken: values beyond r come only from the tail's loop
    assert np.sum(np.abs(a) > ZIG_R) >= 1


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, 700), min_size=1, max_size=5), st.integers(0, 2 ** 40))
def test_a_stream_cut_anywhere_gives_the_same_numbers(sizes, start):
    whole = CounterNormals(11, start).standard_normal(sum(sizes))
    g = CounterNormals(11, start)
    parts = [g.standard_normal(out=np.empty(n)) for n in sizes]
    assert np.array_equal(np.concatenate(parts), whole)
    assert g.position == start + sum(sizes)


def test_the_numbers_are_standard_normal():
    n = 2_000_000
    x = CounterNormals(20261221).standard_normal(n)
    assert abs(x.mean()) < 5 / math.sqrt(n)
    assert abs(x.var() - 1) < 5 * math.sqrt(2 / n)
    assert abs(stats.skew(x)) < 5 * math.sqrt(6 / n)
    assert abs(stats.kurtosis(x)) < 5 * math.sqrt(24 / n)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    # the tail share (its own code path) against 2 P(Z > r)
    p = math.erfc(ZIG_R / math.sqrt(2))
    assert abs(np.mean(np.abs(x) > ZIG_R) - p) < 5 * math.sqrt(p / n)
    # 100 equiprobable bins (the wedges and layers all fall somewhere): chi-square
    edges = stats.norm.ppf(np.linspace(0, 1, 101))
    counts, _ = np.histogram(x, edges)
    assert stats.chisquare(counts).pvalue > 1e-3


def test_streams_are_distinct_and_repeatable():
    a = replan_rng(0, 3).standard_normal(1000)
    assert np.array_equal(a, replan_rng(0, 3).standard_normal(1000))
    others = [replan_rng(0, 4), replan_rng(1, 3), replan_rng(0, 3, robot=0),
              replan_rng(0, 3, run=1)]
    for g in others:
        b = g.standard_normal(1000)
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.15 and not np.array_equal(a, b)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="key"):
        CounterNormals(-1)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        CounterNormals(1).standard_normal(out=np.empty((4, 4))[:, ::2])
    with pytest.raises(ValueError, match="C-contiguous float64"):
        CounterNormals(1).standard_normal(out=np.empty(4, dtype=np.float32))
