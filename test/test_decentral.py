"""Learning on the robots and parallel shards, without ROS: equal to the one-process trainer."""

import numpy as np
import pytest

from stl_pi2_ros import Trainer, train
from stl_pi2_ros.core.decentral import GatheredPI2, RobotLearner, SyncError
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.training.runner import batch_noise, learning_config, rows_noise
from stl_pi2_ros.graph.shards import ShardAssembly, shard_prefix, split_rows


def strip(history):
    return [{k: v for k, v in h.items() if k != "wall_s"} for h in history]


def simulate(scenario, trainer, batch, kff, S):
    """The batch's rollouts, shard by shard, each with the noise of its own rows."""
    law = trainer.law
    pieces = ShardAssembly(split_rows(batch.size, S))
    for k, (lo, hi) in enumerate(pieces.bounds):
        if hi > lo:
            w = rows_noise(scenario, trainer.seed, batch.index, batch.n_samples, lo, hi)
            x, u = scenario.model.rollout(np.ascontiguousarray(kff[lo:hi]), w, law.code, law.gain)
            pieces.offer(k, lo, x, u)
    return pieces.assemble()


def train_on_robots(scenario, seed, S=1, **overrides):
    """``learning: robots`` in one process: a RobotLearner per robot, only weights shared."""
    tr = Trainer(scenario, seed=seed, learning="robots", **overrides)
    robots = [RobotLearner(scenario.T, r, tr.config) for r in range(scenario.R)]
    while not tr.done:
        batch = tr.ask()
        up = tr.update
        for r, rl in enumerate(robots):
            rl.prepare(run=1, seed=seed, batch=batch.index, draws=batch.n_samples,
                       size=batch.size, updates=tr.pi2.k, w=None if up is None else up.w,
                       restart=bool(up and up.restart))
            tr.pi2.gather(r, *rl.report())
        kff = np.concatenate([rl.kff for rl in robots], axis=2)
        x, u = simulate(scenario, tr, batch, kff, S)
        tr.tell(batch, x, u)
    return tr.result()


@pytest.mark.parametrize("S", [1, 2, 3])
def test_learning_on_the_robots_equals_the_central_per_robot_trainer(consensus, S):
    reference = train(consensus, seed=4, iterations=3, samples=7, cov_structure="per_robot")
    got = train_on_robots(consensus, 4, S, iterations=3, samples=7)
    np.testing.assert_array_equal(got.theta, reference.theta)
    assert strip(got.history) == strip(reference.history)
    assert got.pi2_config.cov_structure == "per_robot"


def test_learning_on_the_robots_with_noise_and_restarts(navigation_noisy):
    kw = dict(iterations=4, samples=6, nesterov_restart=True)
    reference = train(navigation_noisy, seed=2, cov_structure="per_robot", **kw)
    got = train_on_robots(navigation_noisy, 2, 2, **kw)
    np.testing.assert_array_equal(got.theta, reference.theta)
    assert strip(got.history) == strip(reference.history)


def test_the_batch_split_across_shards_does_not_change_training(navigation_noisy):
    """Every rollout's noise from its own stream: S simulators give the one-process result."""
    reference = train(navigation_noisy, seed=5, iterations=2, samples=5)
    tr = Trainer(navigation_noisy, seed=5, iterations=2, samples=5)
    while not tr.done:
        b = tr.ask()
        tr.tell(b, *simulate(navigation_noisy, tr, b, b.kff, S=4))
    np.testing.assert_array_equal(tr.result().theta, reference.theta)
    assert strip(tr.history) == strip(reference.history)


def test_rows_noise_of_the_pieces_is_the_batch_noise(navigation_noisy):
    tr = Trainer(navigation_noisy, seed=1, iterations=2, samples=6)
    b = tr.ask()
    whole = batch_noise(navigation_noisy, 1, b)
    for S in (1, 2, 3, 7):
        parts = [rows_noise(navigation_noisy, 1, b.index, b.n_samples, lo, hi)
                 for lo, hi in split_rows(b.size, S)]
        parts = [np.zeros((hi - lo,) + whole.shape[1:]) if p is None else p
                 for p, (lo, hi) in zip(parts, split_rows(b.size, S))]
        np.testing.assert_array_equal(np.concatenate(parts), whole)
    assert rows_noise(navigation_noisy, 1, 1, 6, 6, 7) is None      # the mean row alone


def test_split_rows():
    assert split_rows(101, 1) == [(0, 101)]
    assert split_rows(101, 2) == [(0, 51), (51, 101)]
    assert split_rows(7, 3) == [(0, 3), (3, 5), (5, 7)]
    assert split_rows(1, 3) == [(0, 1), (1, 1), (1, 1)]
    for B in range(1, 30):
        for S in range(1, 9):
            b = split_rows(B, S)
            sizes = [hi - lo for lo, hi in b]
            assert b[0][0] == 0 and b[-1][1] == B and sum(sizes) == B
            assert all(b[i][1] == b[i + 1][0] for i in range(S - 1))
            assert max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError, match="S = 0"):
        split_rows(5, 0)
    assert shard_prefix(0, 1) == "" and shard_prefix(1, 3) == "/shard_1"


def test_shard_assembly_puts_pieces_back_in_row_order():
    rng = np.random.default_rng(0)
    x, u = rng.standard_normal((7, 4, 2)), rng.standard_normal((7, 3, 2))
    a = ShardAssembly(split_rows(7, 3))
    assert a.missing == [0, 1, 2]
    assert a.offer(2, 5, x[5:], u[5:]) == "accepted"
    assert a.offer(2, 5, x[5:], u[5:]) == "duplicate"
    assert a.offer(0, 1, x[1:4], u[1:4]) == "malformed"            # wrong first row
    assert a.offer(1, 3, x[3:6], u[3:6]) == "malformed"            # wrong size
    assert a.offer(5, 0, x, u) == "malformed"                      # no such shard
    assert a.offer(0, 0, x[:3], u[:3]) == "accepted"
    with pytest.raises(RuntimeError, match=r"\[1\]"):
        a.assemble()
    assert a.offer(1, 3, x[3:5], u[3:5]) == "complete"
    x2, u2 = a.assemble()
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(u2, u)
    one = ShardAssembly(split_rows(1, 2))                           # shard 1 is empty
    assert one.missing == [0] and one.offer(1, 1, x[:0], u[:0]) == "malformed"
    assert one.offer(0, 0, x[:1], u[:1]) == "complete"


def test_learning_robots_implies_and_checks_cov_structure(consensus):
    cfg = consensus.pi2
    assert learning_config(cfg, "central") is cfg
    assert learning_config(cfg, "robots").cov_structure == "per_robot"
    assert learning_config(cfg, "robots", "per_robot").cov_structure == "per_robot"
    with pytest.raises(ConfigError, match="cov_structure = 'full' was set explicitly"):
        learning_config(cfg, "robots", "full")
    with pytest.raises(ConfigError, match="learning = 'swarm'"):
        learning_config(cfg, "swarm")
    with pytest.raises(ConfigError, match="explicitly"):
        Trainer(consensus, learning="robots", cov_structure="full")
    tr = Trainer(consensus, learning="robots", iterations=2, samples=3)
    assert isinstance(tr.pi2, GatheredPI2) and tr.config.cov_structure == "per_robot"
    b = tr.ask()
    assert b.theta is None and b.size == 4 and b.n_samples == 3


def test_robot_learner_is_idempotent_per_batch_and_refuses_to_lose_sync(consensus):
    cfg = consensus.pi2.with_overrides(samples=4, cov_structure="per_robot")
    rl = RobotLearner(consensus.T, 1, cfg)
    assert rl.prepare(run=9, seed=0, batch=1, draws=4, size=5, updates=0)
    first, samples = rl.kff.copy(), rl.theta[:4].copy()
    np.testing.assert_array_equal(rl.theta[-1], 0.0)
    assert not rl.prepare(run=9, seed=0, batch=1, draws=4, size=5, updates=0)   # a retry
    np.testing.assert_array_equal(rl.kff, first)
    with pytest.raises(SyncError, match="needs the weights"):
        rl.prepare(run=9, seed=0, batch=2, draws=4, size=5, updates=1, w=np.ones(3) / 3)
    with pytest.raises(SyncError, match="restarted mid-run"):
        rl.prepare(run=9, seed=0, batch=2, draws=4, size=5, updates=3, w=np.ones(4) / 4)
    w = np.array([0.7, 0.1, 0.1, 0.1])
    assert rl.prepare(run=9, seed=0, batch=2, draws=4, size=5, updates=1, w=w)
    updates, theta, cov = rl.report()
    assert updates == 1 and theta.shape == (consensus.T, 2) and cov.shape == (consensus.T, 2, 2)
    np.testing.assert_allclose(theta, np.tensordot(w, samples, axes=1), rtol=0, atol=1e-17)
    np.testing.assert_array_equal(rl.theta[-1], theta)              # the mean row
    # an older batch of the run (a replay, or late) changes nothing, batch 1 included
    before = (rl.report(), rl.kff.copy(), rl.batch)
    assert rl.prepare(run=9, seed=0, batch=1, draws=4, size=5, updates=0) is None
    assert rl.batch == before[2] and rl.report()[0] == before[0][0]
    np.testing.assert_array_equal(rl.kff, before[1])
    np.testing.assert_array_equal(rl.report()[1], before[0][1])
    # a new run starts from theta = 0 again
    assert rl.prepare(run=10, seed=0, batch=1, draws=4, size=5, updates=0)
    np.testing.assert_array_equal(rl.kff, first)


@pytest.mark.parametrize("nesterov", [True, False])
@pytest.mark.parametrize("cut", [1, 2, 4])
def test_a_robot_restored_from_the_learners_copies_goes_on_with_the_same_bits(consensus,
                                                                              nesterov, cut):
    """A controller that lost its block (died, respawned) gets it back from the learner's
    copies of its reports (``BlockCopies``): theta, cov, the Nesterov point and alpha, and the
    generator replayed; then it draws and updates exactly as the block that never stopped.
    """
    from stl_pi2_ros.core.decentral import BlockCopies

    cfg = consensus.pi2.with_overrides(samples=4, cov_structure="per_robot", nesterov=nesterov)
    N, K, T = 4, 6, consensus.T
    rng = np.random.default_rng(5)
    weights = [rng.dirichlet(np.ones(N)) for _ in range(K)]
    restarts = [False, True, False, False, True, False]
    alive = RobotLearner(T, 2, cfg)
    copies = BlockCopies(consensus.R, T, cfg)
    restored = None
    for b in range(1, K + 2):
        draws, size = (N, N + 1) if b <= K else (0, 1)
        w = weights[b - 2] if b > 1 else None
        r = restarts[b - 2] if b > 1 else False
        if b > 1:
            copies.told(r)
        alive.prepare(run=3, seed=7, batch=b, draws=draws, size=size, updates=b - 1, w=w,
                      restart=r)
        copies.add(2, b, *alive.report())
        if b == cut:                            # it dies after reporting batch b: respawned
            restored = RobotLearner(T, 2, cfg)
            batch, updates, theta, theta_hat, cov, alpha = copies.restore_state(2)
            assert (batch, updates) == (b, b - 1)
            restored.restore(3, 7, batch, updates, draws, size, theta, theta_hat, cov, alpha)
            assert not restored.prepare(run=3, seed=7, batch=b, draws=draws, size=size,
                                        updates=b - 1, w=w, restart=r)     # the retry
        elif restored is not None:
            assert restored.prepare(run=3, seed=7, batch=b, draws=draws, size=size,
                                    updates=b - 1, w=w, restart=r)
        if restored is not None:
            np.testing.assert_array_equal(restored.kff, alive.kff)
            np.testing.assert_array_equal(restored.block.theta_hat, alive.block.theta_hat)
            assert restored.block.alpha == alive.block.alpha
            assert restored.report()[0] == alive.report()[0]
            np.testing.assert_array_equal(restored.report()[2], alive.report()[2])
