"""STL robustness: hand-computed traces, properties and slow reference code."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from stl_pi2_ros.core.control_laws import ppc_cols
from stl_pi2_ros.errors import ConfigError, ShapeError
from stl_pi2_ros.core.stl import Conjunction, Predicate, Task, Temporal, sliding_min, smooth_min

R1 = 1


def xtrace(values, y=0.0):
    """A one-robot trace whose x coordinate is ``values``: with the half-plane x >= 0 the
    predicate's robustness trace is exactly ``values``.
    """
    v = np.asarray(values, dtype=float)
    return np.stack([v, np.full_like(v, y)], axis=-1)


HALF_X = Conjunction((Predicate.halfplane(0, (1.0, 0.0), 0.0, R1),))
TRACE = [-1.0, 2.0, 0.5, 3.0, 1.0, -2.0]          # dt = 1, T = 5


def rob(spec, values, dt=1.0):
    T = len(values) - 1
    task = Task((Temporal.parse(spec, HALF_X),), dt, T)
    return float(task.robustness(xtrace(values)))


@pytest.mark.parametrize("spec, expected", [
    ("G[0,inf]", -2.0),
    ("G[1,3]", 0.5),
    ("G[0,2]", -1.0),
    ("F[0,2]", 2.0),
    ("F[2,5]", 3.0),
    ("F[4,inf]", 1.0),
    ("F[0,2] G[0,inf]", -2.0),
    ("F[0,2] G[0,1]", 0.5),          # t1=0: min(-1,2); t1=1: min(2,.5); t1=2: min(.5,3)
    ("F[1,4] G[1,2]", 1.0),          # t1=1: .5, t1=2: min(3,1)=1, t1=3: -2, t1=4: -2 (clipped)
    ("F[0,1] G[2,3]", 1.0),          # t1=0: min(r2,r3)=.5; t1=1: min(r3,r4)=1
])
def test_hand_computed_traces(spec, expected):
    assert rob(spec, TRACE) == pytest.approx(expected, abs=0)


def test_time_bounds_are_seconds():
    # dt = 0.5: F[0,1] covers samples 0, 1, 2; G[1, 1.5] covers samples 2, 3
    values = [-1.0, -1.0, 4.0, 1.0, -3.0]
    assert rob("F[0,1]", values, dt=0.5) == 4.0
    assert rob("F[0,0.9]", values, dt=0.5) == -1.0
    assert rob("G[1,1.5]", values, dt=0.5) == 1.0
    # a bound that is a multiple of dt up to rounding (0.3 / 0.1 = 2.9999999999999996)
    values = [0.0, 0.0, 0.0, 5.0, 0.0]
    assert rob("F[0.3,0.3]", values, dt=0.1) == 5.0


def test_window_after_horizon_rejected():
    with pytest.raises(ConfigError, match="after the horizon"):
        Task((Temporal.parse("F[20,30]", HALF_X),), 1.0, 5)


@pytest.mark.parametrize("bad", ["X[0,1]", "F[1,0]", "G[0,1] G[0,1]", "F[0,a]", "F[-1,2]"])
def test_bad_temporal_strings(bad):
    with pytest.raises(ConfigError):
        Temporal.parse(bad, HALF_X)


def test_predicate_values_by_hand():
    x = np.array([3.0, 4.0])
    assert Predicate.near_point(0, (0, 0), 6.0, 1).h(x) == pytest.approx(1.0)
    assert Predicate.near_point(0, (0, 0), 6.0, 1, within=False).h(x) == pytest.approx(-1.0)
    x2 = np.array([0.0, 0.0, 3.0, 4.0])
    assert Predicate.pair_distance(0, 1, 4.0, 2).h(x2) == pytest.approx(-1.0)
    assert Predicate.pair_distance(0, 1, 4.0, 2, at_most=False).h(x2) == pytest.approx(1.0)
    x3 = np.array([0.0, 0.0, 2.0, 0.0, 1.0, 1.0])   # centroid of p1, p2 is (1, 0); p3 = (1, 1)
    assert Predicate.near_centroid(2, [0, 1], 0.5, 3).h(x3) == pytest.approx(-0.5)
    assert Predicate.near_centroid(2, [0, 1], 0.5, 3, within=False).h(x3) == pytest.approx(0.5)
    assert Predicate.halfplane(0, (0.0, 1.0), 2.0, 1).h(np.array([5.0, 3.0])) == pytest.approx(1.0)


def test_stl_strings():
    p = Predicate.near_point(0, (2.0, 4.2), 0.1, 3)
    f = Temporal.parse("F[0,7] G[0,inf]", Conjunction((p,)))
    assert f.text == "F[0,7] G[0,inf] (|p1 - (2.0, 4.2)| <= 0.1)"
    assert Predicate.pair_distance(0, 1, 1.1, 3).text == "|p1 - p2| <= 1.1"
    assert Predicate.near_centroid(2, [0, 1], 0.1, 3).text == "|p3 - (p1 + p2)/2| <= 0.1"
    assert Predicate.near_point(1, (2.5, 2.5), 1.2, 3,
                                within=False).text == "|p2 - (2.5, 2.5)| >= 1.2"


ALL_PREDICATES = [
    Predicate.near_point(0, (0.5, -0.3), 0.7, 3),
    Predicate.near_point(1, (0.5, -0.3), 0.7, 3, within=False),
    Predicate.pair_distance(0, 2, 1.0, 3),
    Predicate.pair_distance(1, 2, 1.0, 3, at_most=False),
    Predicate.near_centroid(2, [0, 1], 0.2, 3),
    Predicate.near_centroid(0, [1, 2], 0.2, 3, within=False),
    Predicate.halfplane(1, (0.6, -0.8), 0.3, 3),
]


@pytest.mark.parametrize("pred", ALL_PREDICATES, ids=lambda p: p.text)
def test_gradient_finite_difference(pred):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(20, 6))
    g = pred.grad(x)
    eps = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = eps
        fd = (pred.h(x + e) - pred.h(x - e)) / (2 * eps)
        np.testing.assert_allclose(g[:, k], fd, rtol=1e-6, atol=1e-7)


def test_smooth_conjunction():
    rng = np.random.default_rng(2)
    psi = Conjunction(tuple(ALL_PREDICATES[:4]))
    x = rng.normal(size=(50, 6))
    rho_s, g = psi.smooth(x)
    rho = psi.robustness(x)
    # -ln sum exp(-h) lies in [min h - ln P, min h]
    assert np.all(rho_s <= rho + 1e-12)
    assert np.all(rho_s >= rho - math.log(4) - 1e-12)
    h = np.stack([p.h(x) for p in psi.predicates])
    np.testing.assert_allclose(rho_s, -np.log(np.sum(np.exp(-h), axis=0)), rtol=1e-12)
    eps = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = eps
        fd = (psi.smooth(x + e)[0] - psi.smooth(x - e)[0]) / (2 * eps)
        np.testing.assert_allclose(g[:, k], fd, rtol=1e-5, atol=1e-7)
    # a single predicate: the smooth value is the predicate itself
    one = Conjunction((ALL_PREDICATES[0],))
    np.testing.assert_array_equal(one.smooth(x)[0], ALL_PREDICATES[0].h(x))
    # stable for large values
    r, _ = smooth_min(np.array([[1000.0], [1001.0]]), np.zeros((2, 1, 2)))
    assert np.isfinite(r).all()


# ----- slow, obvious reference semantics ---------------------------------------------------
def ref_indices(a, b, dt, T):
    return [k for k in range(T + 1) if a - 1e-9 <= k * dt <= b + 1e-9]


def ref_inner(t1, c, d, dt, T):
    """Samples of the inner window [t1 dt + c, t1 dt + d], clipped to the trace."""
    return ref_indices(t1 * dt + c, t1 * dt + d, dt, T)


def ref_robustness(op, a, b, c, d, r, dt):
    """O(T^2) loops over the samples whose times lie in the windows."""
    T = len(r) - 1
    outer = ref_indices(a, b, dt, T)
    if op == "G":
        return min(r[k] for k in outer)
    if op == "F":
        return max(r[k] for k in outer)
    best = -np.inf
    for t1 in outer:
        inner = ref_inner(t1, c, d, dt, T)
        if inner:
            best = max(best, min(r[k] for k in inner))
    return best


def ref_boolean(op, a, b, c, d, r, dt):
    """Boolean satisfaction by the paper's semantics (sample-wise)."""
    T = len(r) - 1
    outer = ref_indices(a, b, dt, T)
    if op == "G":
        return all(r[k] >= 0 for k in outer)
    if op == "F":
        return any(r[k] >= 0 for k in outer)
    for t1 in outer:
        inner = ref_inner(t1, c, d, dt, T)
        if inner and all(r[k] >= 0 for k in inner):
            return True
    return False


@st.composite
def formulas(draw):
    """Random formulas; bounds are multiples of dt or fall between samples (offset 0.3 dt,
    0.7 dt), so windows may hold fewer samples than their length suggests.
    """
    op = draw(st.sampled_from(["G", "F", "FG"]))
    T = draw(st.integers(4, 25))
    dt = draw(st.sampled_from([1.0, 0.5, 0.1]))
    off = st.sampled_from([0.0, 0.0, 0.3, 0.7])

    def bound(lo_k, hi_k):
        return draw(st.integers(lo_k, hi_k)) * dt + draw(off) * dt

    a = bound(0, T - 1)
    b = draw(st.one_of(st.just(math.inf), st.just(None)))
    if b is None:
        b = a + bound(1, T + 5)
    c = bound(0, 3)
    d = draw(st.one_of(st.just(math.inf), st.just(None)))
    if d is None:
        d = c + bound(0, 6)
    if op == "FG" and a + c > T * dt:
        c = 0.0
    r = draw(arrays(np.float64, (3, T + 1), elements=st.floats(-5, 5, allow_nan=False)))
    return op, a, b, c, d, T, dt, r


def build(op, a, b, c, d, T, dt):
    """The task, or None where a window holds no sample (then the reference agrees)."""
    try:
        return Task((make(op, a, b, c, d),), dt, T)
    except ConfigError:
        outer = ref_indices(a, b, dt, T)
        inner = [ref_inner(t1, c, d, dt, T) for t1 in outer]
        assert not outer or (op == "FG" and not any(inner))
        return None


def fmt(v):
    return "inf" if math.isinf(v) else repr(v)


def make(op, a, b, c, d):
    spec = (f"F[{fmt(a)},{fmt(b)}] G[{fmt(c)},{fmt(d)}]" if op == "FG"
            else f"{op}[{fmt(a)},{fmt(b)}]")
    return Temporal.parse(spec, HALF_X)


@settings(max_examples=300, deadline=None)
@given(formulas())
def test_robustness_matches_reference_and_batching(f):
    op, a, b, c, d, T, dt, r = f
    task = build(op, a, b, c, d, T, dt)
    if task is None:
        return
    x = np.stack([r, np.zeros_like(r)], axis=-1)            # (3, T+1, 2)
    batched = task.robustness(x)
    assert batched.shape == (3,)
    for i in range(3):
        one = task.robustness(x[i])
        assert np.shape(one) == ()
        assert one == batched[i]                                  # batched == per trace
        assert batched[i] == ref_robustness(op, a, b, c, d, r[i], dt)


@settings(max_examples=300, deadline=None)
@given(formulas())
def test_sign_agrees_with_boolean_satisfaction(f):
    op, a, b, c, d, T, dt, r = f
    task = build(op, a, b, c, d, T, dt)
    if task is None:
        return
    for i in range(3):
        rho = float(task.robustness(xtrace(r[i])))
        sat = ref_boolean(op, a, b, c, d, r[i], dt)
        if rho > 0:
            assert sat
        if rho < 0:
            assert not sat


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, (2, 4, 9, 6), elements=st.floats(-3, 3, allow_nan=False)))
def test_conjunction_is_min_of_parts(x):
    psi = Conjunction(tuple(ALL_PREDICATES))
    parts = np.stack([Conjunction((p,)).robustness(x) for p in ALL_PREDICATES])
    np.testing.assert_array_equal(psi.robustness(x), parts.min(axis=0))
    # a task is the min of its subtasks
    subs = tuple(Temporal.parse(s, Conjunction((p,))) for s, p in
                 zip(["G[0,inf]", "F[0,4]", "F[1,3] G[0,2]"], ALL_PREDICATES[:3]))
    task = Task(subs, 1.0, 8)
    sub = task.subtask_robustness(x)
    assert sub.shape == (2, 4, 3)
    np.testing.assert_array_equal(task.robustness(x), sub.min(axis=-1))
    for i, s in enumerate(subs):
        np.testing.assert_array_equal(sub[..., i], Task((s,), 1.0, 8).robustness(x))


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, (7, 6), elements=st.floats(-3, 3, allow_nan=False)))
def test_compiled_psi_robustness_equals_numpy(xs):
    subs = tuple(Temporal.parse("G[0,inf]", Conjunction((p,))) for p in ALL_PREDICATES)
    subs += (Temporal.parse("F[0,inf]", Conjunction(tuple(ALL_PREDICATES[:3]))),)
    task = Task(subs, 1.0, 6)
    fast = task.psi_robustness(xs)
    slow = np.stack([s.psi.robustness(xs) for s in subs], axis=-1)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.integers(1, 40), elements=st.floats(-9, 9, allow_nan=False)),
       st.integers(1, 12))
def test_sliding_min_matches_naive(r, w):
    out = sliding_min(r, w)
    ref = np.array([r[s:s + w].min() for s in range(len(r))])
    np.testing.assert_array_equal(out, ref)


def test_task_shapes_and_errors():
    task = Task((Temporal.parse("G[0,inf]", HALF_X),), 1.0, 5)
    assert task.robustness(np.zeros((6, 2))).shape == ()
    assert task.robustness(np.zeros((2, 3, 6, 2))).shape == (2, 3)
    assert task.psi_robustness(np.zeros((4, 6, 2))).shape == (4, 6, 1)
    with pytest.raises(ValueError, match="T\\+1|6"):
        task.robustness(np.zeros((5, 2)))


def test_nan_states_give_nan_robustness_not_satisfaction():
    task = Task((Temporal.parse("F[0,2]", HALF_X), Temporal.parse("G[0,inf]", HALF_X)), 1.0, 5)
    x = xtrace([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    x[1, 0] = np.nan
    rp = task.psi_robustness(x)
    assert np.isnan(rp[1]).all() and np.isfinite(np.delete(rp, 1, axis=0)).all()
    np.testing.assert_array_equal(rp[..., 0], HALF_X.robustness(x))      # numpy agrees
    assert np.isnan(task.subtask_robustness(x)).all() and np.isnan(task.robustness(x))


def test_a_nan_predicate_makes_its_conjunction_nan_wherever_it_is():
    two = Conjunction((HALF_X.predicates[0], Predicate.halfplane(0, (0.0, 1.0), 0.0, R1)))
    task = Task((Temporal.parse("G[0,inf]", two),), 1.0, 2)
    x = np.zeros((3, 2))
    x[1, 0] = np.nan                           # the first predicate NaN, the second not
    rp = task.psi_robustness(x)[:, 0]
    assert np.isnan(rp[1]) and np.isfinite(rp[[0, 2]]).all()
    np.testing.assert_array_equal(rp, two.robustness(x))


def test_inner_window_without_samples_is_rejected():
    with pytest.raises(ConfigError, match="inner window .* holds no sample"):
        Task((Temporal.parse("F[0,1] G[0.05,0.08]", HALF_X),), 0.1, 20)
    # a bound that dt does not divide but whose window holds a sample is fine
    t = Task((Temporal.parse("F[0,0.35] G[0.05,0.15]", HALF_X),), 0.1, 20)
    r = np.arange(21.0) - 10.0                 # rising: the best t1 is the last, 0.3 s
    assert float(t.robustness(xtrace(r))) == r[3 + 1]


# ----- the compiled Task path against the numpy reference ----------------------------------
@st.composite
def predicates(draw, R):
    """Any predicate of the vocabulary on ``R`` robots."""
    robot = draw(st.integers(0, R - 1))
    num = st.floats(-2, 2, allow_nan=False)
    radius = st.floats(0, 1.5, allow_nan=False)
    shapes = ["point", "halfplane"] + (["pair", "centroid"] if R > 1 else [])
    shape = draw(st.sampled_from(shapes))
    flag = draw(st.booleans())
    if shape == "point":
        return Predicate.near_point(robot, (draw(num), draw(num)), draw(radius), R, within=flag)
    if shape == "halfplane":
        normal = draw(st.tuples(num, num).filter(lambda a: a != (0.0, 0.0)))
        return Predicate.halfplane(robot, normal, draw(num), R)
    other = draw(st.integers(0, R - 1).filter(lambda o: o != robot))
    if shape == "pair":
        return Predicate.pair_distance(robot, other, draw(radius), R, at_most=flag)
    others = sorted({other} | set(draw(st.lists(st.integers(0, R - 1), max_size=2))) - {robot})
    return Predicate.near_centroid(robot, others, draw(radius), R, within=flag)


@st.composite
def temporal_specs(draw, T):
    """``G``, ``F`` or ``FG`` on sample-index bounds (``dt = 1``): finite or ``inf`` ends,
    outer windows past the horizon (clipped), inner windows that run off the end.
    """
    op = draw(st.sampled_from(["G", "F", "FG"]))
    a = draw(st.integers(0, T))
    b = draw(st.one_of(st.just(math.inf), st.integers(a, a + 4), st.integers(a, T + 6)))
    if op != "FG":
        return f"{op}[{a},{fmt(b)}]"
    c = draw(st.integers(0, min(3, T - a)) | st.integers(0, T - a))
    d = draw(st.one_of(st.just(math.inf), st.integers(c, c + 4), st.integers(c, c + T)))
    return f"F[{a},{fmt(b)}] G[{c},{fmt(d)}]"


@st.composite
def signals(draw, shape, scale=3.0):
    """Distinct values (hypothesis' arrays repeat one fill value, where off-by-one windows
    would agree), or small integers with ties.
    """
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if draw(st.booleans()):
        return rng.uniform(-scale, scale, shape)
    return rng.integers(-3, 4, shape).astype(float)


@st.composite
def tasks_and_traces(draw):
    """A random task (1 to 4 subtasks, 1 to 3 predicates each, 1 to 3 robots) and a batch of
    traces with a few NaN coordinates.
    """
    R = draw(st.integers(1, 3))
    T = draw(st.integers(1, 30))
    subs = tuple(Temporal.parse(draw(temporal_specs(T)),
                                Conjunction(tuple(draw(st.lists(predicates(R), min_size=1,
                                                                max_size=3)))))
                 for _ in range(draw(st.integers(1, 4))))
    task = Task(subs, 1.0, T)
    B = draw(st.integers(1, 4))
    x = draw(signals((B, T + 1, 2 * R)))
    for b, t, k in draw(st.lists(st.tuples(st.integers(0, B - 1), st.integers(0, T),
                                           st.integers(0, 2 * R - 1)), max_size=3)):
        x[b, t, k] = np.nan
    return task, x


def reference_subtasks(task, rho_psi):
    """``Temporal.robustness_from_psi`` of every subtask, ``(..., M)``."""
    return np.stack([s.robustness_from_psi(rho_psi[..., i], task.dt)
                     for i, s in enumerate(task.subtasks)], axis=-1)


@settings(max_examples=150, deadline=None)
@given(tasks_and_traces())
def test_compiled_task_equals_numpy_reference(tx):
    task, x = tx
    # numpy's predicates (einsum over all robots) differ in the last bits, and a NaN of a
    # robot a predicate does not name reaches it there (0 * NaN); the kernels read only the
    # named robots, as the PPC law does (test_psi_robustness_has_the_bits_of_the_ppc_law)
    clean = np.where(np.isnan(x), 0.0, x)
    slow = np.stack([s.psi.robustness(clean) for s in task.subtasks], axis=-1)
    np.testing.assert_allclose(task.psi_robustness(clean), slow, rtol=0, atol=1e-12)
    rp = task.psi_robustness(x)
    sub = task.subtask_robustness(x)
    np.testing.assert_array_equal(sub, reference_subtasks(task, rp))  # min/max: exact
    rho = task.robustness(x)
    np.testing.assert_array_equal(rho, np.min(sub, axis=-1))
    np.testing.assert_array_equal(task.subtask_robustness(rho_psi=rp), sub)
    np.testing.assert_array_equal(task.robustness(rho_psi=rp), rho)
    r_all, sub_all, rho_all = task.evaluate(x)
    for got, want in ((r_all, rp), (sub_all, sub), (rho_all, rho)):
        np.testing.assert_array_equal(got, want)
    assert task.evaluate(x, psi=False)[0] is None
    for b in range(x.shape[0]):                  # one trace alone: the serial kernels
        r1, sub1, rho1 = task.evaluate(x[b])
        assert r1.shape == rp.shape[1:] and sub1.shape == (task.M,) and np.shape(rho1) == ()
        np.testing.assert_array_equal(r1, rp[b])
        np.testing.assert_array_equal(sub1, sub[b])
        np.testing.assert_array_equal(task.subtask_robustness(x[b]), sub[b])
        np.testing.assert_array_equal(task.subtask_robustness(rho_psi=rp[b]), sub[b])
        np.testing.assert_array_equal(rho1, rho[b])
        np.testing.assert_array_equal(task.robustness(x[b]), rho[b])
        np.testing.assert_array_equal(task.robustness(rho_psi=rp[b]), rho[b])


@settings(max_examples=150, deadline=None)
@given(tasks_and_traces(), st.data())
def test_compiled_temporal_operators_equal_numpy_on_any_rho_psi(tx, data):
    """From ``rho_psi`` directly, with infinities and NaN anywhere (a NaN in the samples an
    operator reads makes it NaN, as numpy's min, max and minimum.accumulate do).
    """
    task, x = tx
    shape = (x.shape[0], task.T + 1, task.M)
    r = data.draw(signals(shape, scale=5.0))
    index = st.tuples(*(st.integers(0, n - 1) for n in shape))
    for v in (np.inf, -np.inf, np.nan):
        for idx in data.draw(st.lists(index, max_size=3)):
            r[idx] = v
    ref = reference_subtasks(task, r)
    np.testing.assert_array_equal(task.subtask_robustness(rho_psi=r), ref)
    np.testing.assert_array_equal(task.robustness(rho_psi=r), np.min(ref, axis=-1))
    np.testing.assert_array_equal(task.subtask_robustness(rho_psi=r[0]), ref[0])
    np.testing.assert_array_equal(task.subtask_robustness(rho_psi=r[None]), ref[None])


@settings(max_examples=50, deadline=None)
@given(tasks_and_traces())
def test_psi_robustness_has_the_bits_of_the_ppc_law(tx):
    """The PPC kernel's ``h_j`` (through ``predicate_v_cols``) and the robustness kernel's
    column arithmetic agree to the last bit, so the law acts on the robustness that is
    evaluated.
    """
    task, x = tx
    f = task.flat
    P, M, S = f.kind.shape[0], task.M, task.T + 1
    rp = task.psi_robustness(x)
    for b in range(x.shape[0]):
        # every sample of the trace as one column of the law's block
        X = np.ascontiguousarray(x[b].T)
        h, s, dv0, dv1 = (np.empty((P, S)) for _ in range(4))
        vec = [np.empty(S) for _ in range(4)]
        ppc_cols(X, 0, *f.arrays, np.zeros((1, M)), np.ones(M), np.ones((M, 5)), np.zeros(M),
                 0, task.n_robots or f.W.shape[1], h, s, dv0, dv1, *vec, np.zeros_like(X))
        want = np.stack([np.min(h[f.sub_start[i]:f.sub_start[i + 1]], axis=0)
                         for i in range(M)], axis=-1)
        np.testing.assert_array_equal(rp[b], want)


def test_the_compiled_path_by_hand():
    """A trace of the half-plane x >= 0 (rho_psi = x): every operator once, clipped windows."""
    r = [3.0, -1.0, 2.0, 5.0, 0.5, 4.0]                    # T = 5
    specs = {"G[1,3]": -1.0, "F[4,9]": 4.0, "F[0,1] G[2,inf]": 0.5, "F[2,5] G[1,2]": 4.0,
             "F[0,0] G[0,1]": -1.0}
    task = Task(tuple(Temporal.parse(s, HALF_X) for s in specs), 1.0, 5)
    np.testing.assert_array_equal(task.subtask_robustness(xtrace(r)), list(specs.values()))
    assert task.robustness(xtrace(r)) == -1.0
    x = xtrace(r)
    x[5, 0] = np.nan                      # read by F[4,9], F[0,1] G[2,inf], F[2,5] G[1,2]
    sub = task.subtask_robustness(x)
    np.testing.assert_array_equal(np.isnan(sub), [False, True, True, True, False])
    assert np.isnan(task.robustness(x))


def test_rho_psi_of_the_wrong_shape_is_rejected():
    task = Task((Temporal.parse("G[0,inf]", HALF_X),), 1.0, 5)
    with pytest.raises(ShapeError, match="rho_psi"):
        task.subtask_robustness(rho_psi=np.zeros((5, 1)))
    with pytest.raises(ShapeError, match="rho_psi"):
        task.robustness(rho_psi=np.zeros((6, 2)))
    with pytest.raises(ShapeError, match="columns"):
        task.robustness(np.zeros((6, 3)))


# ----- the samples every evaluation takes the minimum over (Task.always) ---------------------
@pytest.mark.parametrize("spec, T, want", [
    ("G[2,5]", 10, (2, 5)),
    ("G[0,inf]", 10, (0, 10)),
    ("F[0,7]", 10, (0, -1)),                    # a maximum: none
    ("F[0,3] G[0,inf]", 10, (3, 10)),           # every t1 <= 3 holds from t1 on: 3..T
    ("F[1,3] G[2,4]", 10, (5, 5)),              # windows [t1+2, t1+4], t1 = 1..3: only 5
    ("F[1,3] G[0,1]", 10, (3, 2)),              # [1,2] and [3,4] share nothing: empty
    ("F[0,9] G[2,inf]", 10, (10, 10)),          # t1 + 2 > 10 is not read: t1 <= 8, so 10
])
def test_always_samples_by_hand(spec, T, want):
    psi = Conjunction((Predicate.halfplane(0, (1.0, 0.0), 0.0, 1),))
    task = Task((Temporal.parse(spec, psi),), 1.0, T)
    assert tuple(task.always[0]) == want


@settings(max_examples=200, deadline=None)
@given(tasks_and_traces(), st.data())
def test_always_samples_cap_the_robustness(tx, data):
    """At every sample ``t`` of ``Task.always[i]``, ``rho_i(r) = min(rho_i(r'), r(t))`` where
    ``r'`` raises ``r(t)`` by any amount: ``r(t)`` is a cap every branch of the formula takes.
    """
    task, x = tx
    r = data.draw(signals((task.T + 1, task.M), scale=5.0))
    sub = task.subtask_robustness(rho_psi=r)
    for i, (first, last) in enumerate(task.always):
        for t in range(first, last + 1):
            up = r.copy()
            up[t, i] += data.draw(st.floats(0.0, 10.0, allow_nan=False))
            assert sub[i] == min(task.subtask_robustness(rho_psi=up)[i], r[t, i]), (i, t)
