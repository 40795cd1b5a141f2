"""Same bits on every scenario, with the CPU loaded (issue #18): random scenarios (robots,
graphs, predicates, temporal operators, noise), the node path (one controller per robot
answering encoded states with ``Model.commands``, a ``StepBarrier``, the simulator's
``Model.integrate``, shards of rows) against the fused rollout run on every numba thread count,
while a busy process and a thread doing BLAS work compete for the two cores; and the training
through the learner's state machine (both learning modes, both weightings) against ``train``.
"""


import numba
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stl_pi2_ros import train
from stl_pi2_ros.core.control_laws import LAW_PPC
from stl_pi2_ros.graph.lockstep import ControllerState, StepBarrier
from stl_pi2_ros.graph.protocol import Command, Feedforward, State, decode, encode
from stl_pi2_ros.graph.shards import split_rows
from stl_pi2_ros.scenario.loader import Scenario
from stl_pi2_ros.training.runner import Batch, batch_noise

from test_learner_machine import drive, make, strip


# ----- random scenarios --------------------------------------------------------------------
def _funnel(rng_draw, eventually):
    rho_max = rng_draw(st.sampled_from([0.1, 0.5, 1.0]))
    if eventually:
        return {"rho_max": rho_max, "gamma_0": rng_draw(st.sampled_from([-4.0, -2.0])),
                "gamma_inf": "rho_min"}
    return {"rho_max": rho_max, "gamma_0": -1.0, "gamma_inf": "rho_min"}


@st.composite
def scenarios(draw):
    R = draw(st.integers(1, 5))
    coord = st.floats(-3.0, 3.0, allow_nan=False).map(lambda v: round(v, 3))
    x0 = [[draw(coord), draw(coord)] for _ in range(R)]
    robot = st.integers(1, R)
    preds = [st.builds(lambda r, c, rad, op: {"type": "point", "robot": r, "op": op,
                                              "center": c, "radius": rad},
                       robot, st.tuples(coord, coord).map(list),
                       st.floats(0.1, 1.5).map(lambda v: round(v, 3)),
                       st.sampled_from(["within", "outside"])),
             st.builds(lambda r, n, off: {"type": "halfplane", "robot": r, "normal": n,
                                          "offset": off},
                       robot, st.sampled_from([[1.0, 0.0], [0.0, 1.0], [0.6, -0.8]]), coord)]
    if R >= 2:
        pair = st.lists(robot, min_size=2, max_size=2, unique=True)
        preds.append(st.builds(lambda rb, d, op: {"type": "pair", "robots": rb, "op": op,
                                                  "distance": d},
                               pair, st.floats(0.2, 2.0).map(lambda v: round(v, 3)),
                               st.sampled_from(["at_most", "at_least"])))
        group = st.lists(robot, min_size=2, max_size=R, unique=True)
        preds.append(st.builds(lambda g, rad, op: {"type": "centroid", "robot": g[0],
                                                   "others": g[1:], "op": op, "radius": rad},
                               group, st.floats(0.1, 1.0).map(lambda v: round(v, 3)),
                               st.sampled_from(["within", "outside"])))
    task = []
    for i in range(draw(st.integers(1, 5))):
        temporal = draw(st.sampled_from(["F[0,1.5] G[0,inf]", "G[0,inf]", "F[0.5,2]",
                                         "G[0.3,1.2]", "F[0,1] G[0,0.5]"]))
        eventually = temporal.startswith("F")
        psi = [draw(st.one_of(*preds)) for _ in range(draw(st.integers(1, 3)))]
        task.append({"temporal": temporal, "psi": psi, "funnel": _funnel(draw, eventually),
                     "transform": {"beta": 1.0, "B": 6.0, "xi_c": 0.5}})
    edges = [[i, j] for i in range(1, R + 1) for j in range(i + 1, R + 1)]
    graph = draw(st.one_of(st.just("complete"), st.just("none"),
                           st.lists(st.sampled_from(edges), unique_by=tuple).map(
                               lambda e: e or "none") if edges else st.just("none")))
    noise = draw(st.sampled_from([0.0, 0.1]))
    mix = draw(st.sampled_from(["uniform", "per_robot"]))
    d = {"name": "random", "dt": 0.05, "horizon": 2.5, "robots": [f"r{i + 1}" for i in range(R)],
         "initial_state": x0, "dynamics": {"coupling": draw(st.sampled_from([0.0, 0.1])),
                                           "graph": graph},
         "input_bound": draw(st.sampled_from([1.0, 0.5])), "process_noise": {"std": noise},
         "rho_min": 0.02, "task": task, "cost": {"name": "energy"},
         "base_law": {"type": "ppc", "mix": mix}}
    return Scenario.from_dict(d)


def through(header, payload):
    dims, flat, offset = encode(header, payload)
    return decode(type(header), flat.copy(), offset, dims)


def node_path(s, batch, noise, S):
    """The graph's arithmetic without rclpy: per shard, a simulator (barrier + integrate) and
    one controller per robot answering decoded states with its own feedforward.
    """
    m, T, n, R = s.model, s.T, s.n, s.R
    kff = batch.kff
    xs_all, us_all = [], []
    for lo, hi in split_rows(batch.size, S):
        if hi == lo:
            continue
        B = hi - lo
        ctrl = [ControllerState(T) for _ in range(R)]
        for r in range(R):
            full = np.zeros((T, B, n))
            full[:, :, 2 * r:2 * r + 2] = kff[lo:hi, :, 2 * r:2 * r + 2].transpose(1, 0, 2)
            hf, _ = through(Feedforward(1, 2, r, lo, LAW_PPC, 1.0, 0),
                            np.ascontiguousarray(kff[lo:hi, :, 2 * r:2 * r + 2]))
            ctrl[r].set_feedforward(hf, full, B)
        barrier = StepBarrier(s.robots)
        barrier.start(1, 2, 1, B)
        x = np.broadcast_to(m.x0, (B, n)).copy()
        xs, us = [x], []
        for t in range(T):
            hs, xv = through(State(1, 2, 1, t, t * s.dt), x)
            for r in reversed(range(R)):             # the commands arrive in any order
                assert ctrl[r].offer_state(hs, xv) == "ready"
                c = ctrl[r]
                u_r = m.commands(xv, t, c.feedforward[t], c.law, c.gain, robots=(r, r + 1))
                hc, uc = through(Command(1, 2, 1, t, r), u_r)
                barrier.offer(r, hc, uc)
            u = barrier.assemble()
            x = m.integrate(x, u, None if noise is None else noise[lo:hi, t])
            barrier.advance()
            xs.append(x)
            us.append(u)
        xs_all.append(np.stack(xs, axis=1))
        us_all.append(np.stack(us, axis=1))
    return np.concatenate(xs_all), np.concatenate(us_all)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(s=scenarios(), B=st.integers(1, 9), S=st.integers(1, 3), seed=st.integers(0, 50))
def test_node_path_equals_the_fused_rollout_to_the_bit_under_load(loaded_cpu, s, B, S, seed):
    rng = np.random.default_rng(seed)
    batch = Batch(index=2, theta=rng.normal(0, 0.05, (B, s.T, s.n)), n_samples=max(B - 1, 0),
                  lam=1.0)
    noise = batch_noise(s, seed, batch)
    before = numba.get_num_threads()
    try:
        fused = []
        for k in range(1, before + 1):           # every partition of the parallel rollout
            numba.set_num_threads(k)
            fused.append(s.model.rollout(batch.theta, noise, LAW_PPC, 1.0, cumulative=True))
    finally:
        numba.set_num_threads(before)
    x, u = node_path(s, batch, noise, S)
    for fx, fu in fused:
        assert np.array_equal(fx, x, equal_nan=True) and np.array_equal(fu, u, equal_nan=True)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(s=scenarios(), S=st.integers(1, 2), seed=st.integers(0, 20),
       weighting=st.sampled_from(["trajectory", "per_robot"]))
def test_training_through_the_machine_equals_train_under_load(loaded_cpu, s, S, seed, weighting):
    """Both learning modes through the learner's state machine (shards, the robots' own
    learners) against the one-process ``train``: the same theta and history bits.
    """
    kw = dict(iterations=2, samples=5, cov_structure="per_robot", weighting=weighting)
    ref = train(s, seed=seed, **kw)
    for learning in ("central", "robots"):
        graph, m, clock = make(s, S=S, learning=learning, seed=seed, **kw)
        drive(graph, clock, lambda: m.done)
        assert m.status == "finished", m.error
        assert np.array_equal(m.trainer.result().theta, ref.theta), learning
        assert strip(m.trainer.history) == strip(ref.history), learning
