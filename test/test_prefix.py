"""``kernels.prefix.base_plus_cumsum`` against numpy's cumsum and add, to the bit."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros.kernels.prefix import base_plus_cumsum


def test_by_hand():
    inc = np.array([[[1.0, 10.0], [2.0, 20.0], [3.0, 30.0]]])
    base = np.array([[0.5, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    out = np.empty_like(inc)
    base_plus_cumsum(inc, base, out)
    assert out.tolist() == [[[1.5, 10.0], [3.0, 31.0], [5.0, 60.0]]]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 5), st.integers(1, 40), st.integers(1, 6), st.integers(0, 4),
       st.integers(0, 2 ** 32 - 1))
def test_equals_numpy_on_strided_rows(N, T, d, head, seed):
    rng = np.random.default_rng(seed)
    inc = rng.standard_normal((N, T, d)) * 10.0 ** rng.integers(-8, 3, size=(N, T, d))
    base = rng.standard_normal((T, d))
    rows = np.full((N + 1, T + head, d), np.nan)
    base_plus_cumsum(inc, base, rows[:N, head:])         # a strided view, as the replanner's
    ref = np.cumsum(inc, axis=1) + base
    assert np.array_equal(rows[:N, head:], ref)
    assert np.isnan(rows[:N, :head]).all() and np.isnan(rows[N]).all()   # nothing else written
