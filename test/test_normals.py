"""Standard normals drawn ahead (``normals.Prefetch``, ``PI2.prefetch``): the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from stl_pi2_ros.core.normals import Prefetch
from stl_pi2_ros.core.pi2 import PI2, PI2Config
from stl_pi2_ros.training.runner import Trainer, run


def test_taken_normals_are_the_generators_next_and_it_moves_past_them():
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    pf = Prefetch([a], [(3, 4, 2)])
    z = pf.take(0, a, (3, 4, 2))
    np.testing.assert_array_equal(z, b.standard_normal((3, 4, 2)))
    np.testing.assert_array_equal(a.standard_normal(7), b.standard_normal(7))


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.MT19937,
                                           np.random.Philox, np.random.SFC64])
def test_every_bit_generator_gives_its_own_numbers(bit_generator):
    a, b = np.random.Generator(bit_generator(9)), np.random.Generator(bit_generator(9))
    pf = Prefetch([a], [(50,)])
    np.testing.assert_array_equal(pf.take(0, a, (50,)), b.standard_normal(50))
    np.testing.assert_array_equal(a.standard_normal(5), b.standard_normal(5))


def test_a_generator_touched_meanwhile_is_left_as_it_is():
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    pf = Prefetch([a], [(10,)])
    a.random()                                   # someone else drew from it
    b.random()
    assert pf.take(0, a, (10,)) is None
    np.testing.assert_array_equal(a.standard_normal(10), b.standard_normal(10))


def test_another_shape_or_generator_is_refused():
    a, b = np.random.default_rng(1), np.random.default_rng(1)
    pf = Prefetch([a], [(4, 2)])
    assert pf.take(0, a, (2, 4)) is None
    assert pf.take(0, b, (4, 2)) is None
    np.testing.assert_array_equal(a.standard_normal(3), b.standard_normal(3))


def test_a_failed_draw_is_refused_and_out_is_checked():
    a = np.random.default_rng(1)
    state = a.bit_generator.state
    pf = Prefetch([a], [(4,)], out=[np.empty(4, dtype=np.int64)])   # numpy refuses int output
    assert pf.take(0, a, (4,)) is None and pf.error is not None
    assert a.bit_generator.state == state
    with pytest.raises(ValueError, match="shapes"):
        Prefetch([a], [(4,)], out=[np.empty(5)])


@pytest.mark.parametrize("groups", [None, [[0, 1], [2, 3], [4, 5]], [[0, 3], [1, 4], [2, 5]]],
                         ids=["full", "per_robot", "interleaved"])
def test_pi2_samples_are_the_same_with_and_without_prefetch(groups):
    T, m, N = 30, 6, 8
    cfg = PI2Config(samples=N, iterations=5)

    def make():
        rng = (np.random.default_rng(3) if groups is None
               else [np.random.default_rng(3 + i) for i in range(len(groups))])
        return PI2(np.zeros((T, m)), cfg, rng, groups=groups)

    plain, ahead = make(), make()
    ahead.prefetch(True)
    adopted = []
    real_take = Prefetch.take

    def counted(self, i, rng, shape):
        z = real_take(self, i, rng, shape)
        adopted.append(z is not None)
        return z

    Prefetch.take = counted
    for k in range(5):
        s0, s1 = plain.ask(), ahead.ask()
        np.testing.assert_array_equal(s0, s1)
        J = np.sum(s0 ** 2, axis=(1, 2)) + k
        plain.tell(s0, J)
        ahead.tell(s1, J)
        if k == 2:                                # a generator used between two asks
            plain.blocks[0].rng.random()
            ahead.blocks[0].rng.random()
    ahead.prefetch(False)
    Prefetch.take = real_take
    np.testing.assert_array_equal(plain.ask(), ahead.ask())
    np.testing.assert_array_equal(plain.cov, ahead.cov)
    blocks = len(ahead.blocks)                 # asks 2-5 take a prefetch; ask 4 finds the
    assert adopted == [True] * blocks * 2 + [False] + [True] * (blocks - 1) + [True] * blocks


def test_run_with_prefetch_trains_the_same_bits(consensus, monkeypatch):
    calls = []
    real = PI2.prefetch

    def spy(self, on=True):
        calls.append(on)
        return real(self, on)

    monkeypatch.setattr(PI2, "prefetch", spy)
    results = {}
    for ahead in (False, True):
        calls.clear()
        timings = {}
        results[ahead] = run(Trainer(consensus, seed=0, iterations=3, samples=6),
                             timings=timings, prefetch=ahead)
        assert calls == [ahead, False]               # on (or not) for the run, off after it
        assert set(timings) == {"ask", "rollout", "tell", "callback"}
        assert all(v >= 0.0 for v in timings.values())
    np.testing.assert_array_equal(results[False].theta, results[True].theta)
    assert results[False].history[-1]["cost"] == results[True].history[-1]["cost"]
