"""Credit assignment per robot (``weighting: per_robot``, ``core.credit``)."""

import numpy as np
import pytest

from stl_pi2_ros import load_scenario, train
from stl_pi2_ros.core.credit import cost_shares, local_objective, local_robustness
from stl_pi2_ros.core.pi2 import PI2Config, penalty
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.scenario.families import generate
from stl_pi2_ros.scenario.loader import Scenario
from stl_pi2_ros.training.runner import Trainer


def test_the_subtask_to_robot_map_of_the_three_robots(consensus):
    """By hand from config/consensus.yaml: phi1 and phi5 are robot 1's, phi2 and phi6 robot
    2's, phi3 and phi4 couple 1 and 2, phi7 the drone 3 with the midpoint of 1 and 2.
    """
    hand = np.array([[1, 0, 0],
                     [0, 1, 0],
                     [1, 1, 0],
                     [1, 1, 0],
                     [1, 0, 0],
                     [0, 1, 0],
                     [1, 1, 1]], dtype=bool)
    assert np.array_equal(consensus.robot_map, hand)


def test_local_objective_by_hand(consensus):
    """Two rollouts with constant inputs: robot r's energy is dt T |u_r|^2; its robustness
    the least of its subtasks'; J_r = C_r + lam (rho_min - rho_r)^3 where below rho_min.
    """
    s = consensus
    B, T = 2, s.T
    u = np.zeros((B, T, 6))
    u[0, :, 0:2] = [0.3, 0.4]          # |u_1| = 0.5: energy 0.01 * 1000 * 0.25 = 2.5
    u[0, :, 4:6] = [0.6, 0.8]          # |u_3| = 1: 10.0
    u[1, :, 2:4] = [0.0, 0.2]          # |u_2| = 0.2: 0.4
    x = np.zeros((B, T + 1, 6))
    shares = cost_shares(s, x, u, None)
    np.testing.assert_allclose(shares, [[2.5, 0.0, 10.0], [0.0, 0.4, 0.0]], rtol=1e-12)
    np.testing.assert_allclose(shares.sum(axis=1), s.cost(x, u, rho_psi=np.zeros((B, T + 1, 7))),
                               rtol=1e-12)
    sub = np.array([[0.5, -0.1, 0.3, 0.2, 0.05, 0.4, 0.01],
                    [-1.0, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3]])
    # robot 1: phi1, 3, 4, 5, 7; robot 2: phi2, 3, 4, 6, 7; robot 3: phi7
    rho_r = local_robustness(s.robot_map, sub)
    np.testing.assert_array_equal(rho_r, [[0.01, -0.1, 0.01], [-1.0, 0.2, 0.3]])
    lam = 100.0
    J = local_objective(s, x, u, sub, None, lam)
    want = np.array([[2.5 + lam * 0.01 ** 3, 0.0 + lam * 0.12 ** 3, 10.0 + lam * 0.01 ** 3],
                     [0.0 + lam * 1.02 ** 3, 0.4, 0.0]]).T
    np.testing.assert_allclose(J, want, rtol=1e-12)


def test_a_robot_in_no_subtask_has_no_penalty():
    m = np.array([[True, False]])
    r = local_robustness(m, np.array([[-5.0]]))
    assert r[0, 0] == -5.0 and r[0, 1] == np.inf
    assert penalty(r, 0.02, 10.0)[0, 1] == 0.0


@pytest.mark.parametrize("name", ["navigation.yaml", "squads1"])
def test_per_robot_weighting_with_one_robot_is_the_global_weighting_to_the_bit(config_dir,
                                                                               name):
    """One robot: J_0 is J, so the weights, theta and the whole history are the same bits
    (navigation's cost is a subtask's time, squads1's an energy).
    """
    s = (load_scenario(config_dir / name) if name.endswith(".yaml")
         else Scenario.from_dict(generate("squads", 1)))
    assert s.R == 1
    kw = dict(seed=4, iterations=4, samples=12, cov_structure="per_robot")
    a = train(s, weighting="trajectory", **kw)
    b = train(s, weighting="per_robot", **kw)
    np.testing.assert_array_equal(a.theta, b.theta)
    strip = lambda h: [{k: v for k, v in e.items() if k != "wall_s"} for e in h]  # noqa: E731
    assert strip(a.history) == strip(b.history)


def test_per_robot_weights_differ_per_robot_and_update_each_block_with_its_own(consensus):
    tr = Trainer(consensus, seed=1, iterations=2, samples=8, cov_structure="per_robot",
                 weighting="per_robot")
    batch = tr.ask()
    x, u = consensus.model.rollout(batch.theta, None, tr.law.code, tr.law.gain,
                                   cumulative=True)
    tr.tell(batch, x, u)
    w = tr.update.w
    assert w.shape == (3, 8)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert not np.array_equal(w[0], w[2])
    for r, g in enumerate(tr.pi2.groups):        # theta_r = sum_i w_ri samples_ir
        np.testing.assert_allclose(tr.pi2.theta[:, g],
                                   np.tensordot(w[r], batch.theta[:8][:, :, g], axes=1),
                                   rtol=0, atol=1e-15)


def test_per_robot_weighting_needs_per_robot_blocks():
    with pytest.raises(ConfigError, match="cov_structure"):
        PI2Config(weighting="per_robot")
    with pytest.raises(ConfigError, match="weighting"):
        PI2Config(weighting="robots")
    assert PI2Config().weighting == "trajectory"          # the default stays global


@pytest.mark.parametrize("temperature", ["fixed", "ess"])
def test_per_robot_temperatures_are_one_per_robot(consensus, temperature):
    """last_h holds one temperature per robot, iteration after iteration (it once nested the
    previous iteration's array into the next).
    """
    tr = Trainer(consensus, seed=1, iterations=3, samples=8, cov_structure="per_robot",
                 weighting="per_robot", temperature=temperature)
    for _ in range(4):
        batch = tr.ask()
        x, u = consensus.model.rollout(batch.theta, None, tr.law.code, tr.law.gain,
                                       cumulative=True)
        tr.tell(batch, x, u)
        if tr.update is not None:
            assert np.shape(tr.pi2.last_h) == (3,)
    if temperature == "fixed":
        assert np.all(tr.pi2.last_h == consensus.pi2.h)


def test_a_robot_takes_its_row_of_flattened_per_robot_weights(consensus):
    """The RobotUpdate payload has one axis: per-robot weights travel as (R N,) robot-major;
    each robot's learner applies the same update from them as from (R, N).
    """
    from stl_pi2_ros.core.decentral import RobotLearner, SyncError

    cfg = consensus.pi2.with_overrides(cov_structure="per_robot", weighting="per_robot",
                                       samples=4)
    w = np.random.default_rng(0).dirichlet(np.ones(4), size=3)        # (3, 4)
    for r in range(3):
        a, b = RobotLearner(consensus.T, r, cfg), RobotLearner(consensus.T, r, cfg)
        for rl, ww in ((a, w), (b, w.ravel())):
            rl.prepare(1, 5, 1, 4, 5, 0)
            rl.prepare(1, 5, 2, 4, 5, 1, ww)
        np.testing.assert_array_equal(a.block.theta, b.block.theta)
        assert np.any(a.block.theta != 0)
    c = RobotLearner(consensus.T, 2, cfg)
    c.prepare(1, 5, 1, 4, 5, 0)
    with pytest.raises(SyncError, match="2 robots"):
        c.prepare(1, 5, 2, 4, 5, 1, w[:2].ravel())
