"""Scenario families (``stl-pi2 scenario NAME --robots M``): valid scenarios for M = 1 .. 64."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stl_pi2_ros import load_scenario
from stl_pi2_ros.cli import main
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.scenario.families import (FAMILIES, RING_ARC, RING_CLEARANCE, RING_GAP,
                                           RING_SPACING, generate, ring, squads, write)
from stl_pi2_ros.scenario.loader import Scenario

M_RANGE = st.integers(min_value=1, max_value=64)


def built(M, name="squads"):
    return Scenario.from_dict(generate(name, M))


@pytest.mark.parametrize("name", sorted(FAMILIES))
@settings(max_examples=25, deadline=None)
@given(M=M_RANGE)
def test_family_is_a_valid_scenario_with_unique_names(name, M):
    s = built(M, name)
    assert s.R == M
    assert len(set(s.robots)) == M and len(set(s.subtask_names)) == len(s.subtasks)
    assert s.x0.shape == (2 * M,)
    # every robot takes part in a subtask
    assert s.robot_map.any(axis=0).all()
    # the robots' starts are distinct points
    p = s.x0.reshape(M, 2)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(M) * 1e9
    assert d.min() > 0.5


@pytest.mark.parametrize("name", sorted(FAMILIES))
@settings(max_examples=25, deadline=None)
@given(M=M_RANGE)
def test_family_every_goal_is_reachable_by_its_deadline(name, M):
    """Every eventually-subtask's target can be reached at the input bound before its
    deadline ``b``: a point goal from the robot's start, a centroid within reach of the
    follower's start by where the others can be at ``b``.
    """
    s = built(M, name)
    p0 = s.x0.reshape(M, 2)
    for st_, row in zip(s.subtasks, s.robot_map):
        f = st_.formula
        if not f.is_eventually:
            continue
        for pred in f.psi.predicates:
            w = np.array(pred.weights)
            robots = np.flatnonzero(w)
            # |v(x0)| - r is how far v must travel; each robot moves at most umax * b, and v
            # is a combination with weights w: it moves at most sum |w_r| umax_r b
            v0 = w @ p0 - np.array(pred.center)
            reach = float(np.sum(np.abs(w[robots]) * s.input_bound[robots])) * f.b
            assert np.linalg.norm(v0) - pred.radius < reach, (st_.name, M)
        assert row.sum() >= 1


@pytest.mark.parametrize("name", sorted(FAMILIES))
@settings(max_examples=25, deadline=None)
@given(M=M_RANGE)
def test_family_no_subtask_is_infeasible_at_time_zero(name, M):
    """At ``t = 0`` every state is inside its funnel (``rho^psi(x0) > gamma(0)``, so the PPC
    law is defined) and every always-subtask from 0 already holds with ``rho_min``.
    """
    s = built(M, name)
    x = np.broadcast_to(s.x0, (s.T + 1, s.n))
    rho0 = s.task.psi_robustness(x)[0]
    for i, st_ in enumerate(s.subtasks):
        gamma0 = float(st_.funnel.gamma(np.array([0.0]))[0])
        assert rho0[i] > gamma0, (st_.name, rho0[i], gamma0)
        if not st_.formula.is_eventually and st_.formula.a == 0:
            assert rho0[i] >= s.rho_min, (st_.name, rho0[i])


def test_three_robots_are_the_papers_consensus_task(config_dir):
    """M = 3 is config/consensus.yaml's task, dynamics and start; with the paper's mix, its
    base law to the bit.
    """
    d = generate("squads", 3)
    d["base_law"]["mix"] = "uniform"
    s, c = Scenario.from_dict(d), load_scenario(config_dir / "consensus.yaml")
    assert s.stl == c.stl
    assert np.array_equal(s.model.F, c.model.F) and np.array_equal(s.x0, c.x0)
    xs, us = s.rollout()
    xc, uc = c.rollout()
    assert np.array_equal(xs, xc) and np.array_equal(us, uc)


def test_squads_counts_for_hand_checked_sizes():
    # 7 subtasks per full squad, a lane per neighbouring pair of a row; a pair squad has 6
    # (2 goals, near, apart, 2 avoid), a scout 2 (goal, avoid)
    assert len(built(1).subtasks) == 2
    assert len(built(2).subtasks) == 6
    assert len(built(6).subtasks) == 7 + 1 + 7
    assert len(built(7).subtasks) == 7 + 1 + 7 + 1 + 2
    # 18 robots = 6 squads in one row (5 lanes); the 7th squad starts a new row (no lane)
    assert len(built(21).subtasks) == 7 * 7 + 5


def test_families_refuse_a_bad_robot_count():
    for family in (squads, ring):
        for bad in (0, -1, 2.5, True, 10 ** 6):
            with pytest.raises(ConfigError, match="--robots"):
                family(bad)
    with pytest.raises(ConfigError, match="family"):
        generate("nope", 3)


def test_the_written_file_loads_to_the_same_scenario(tmp_path):
    for name in FAMILIES:
        path = write(name, 5, tmp_path / f"{name}.yaml")
        a, b = load_scenario(path), built(5, name)
        assert a.stl == b.stl and a.pi2 == b.pi2 and np.array_equal(a.x0, b.x0)
        assert math.isclose(a.horizon, b.horizon)


def test_cli_scenario_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "s12.yaml"
    assert main(["scenario", "squads", "--robots", "12", "--out", str(out)]) == 0
    assert "12 robot(s)" in capsys.readouterr().out
    assert load_scenario(out).R == 12
    assert main(["scenario", "squads", "--robots", "0", "--out", str(out)]) == 2
    assert "--robots" in capsys.readouterr().err


def test_base_law_mix_per_robot_by_hand():
    """squads with 4 robots: a squad (robots 1-3) and a scout (4) sharing a lane with robot 1.
    Subtasks per robot n = [6, 5, 1, 3]; beta_i = 1 / max over the subtask's robots.
    """
    s = built(4)
    assert s.subtask_names == ("s1_goal_a", "s1_goal_b", "s1_near", "s1_apart", "s1_avoid_a",
                               "s1_avoid_b", "s1_follow", "s1_lane", "s2_goal_a", "s2_avoid_a")
    assert s.robot_map.sum(axis=0).tolist() == [6, 5, 1, 3]
    want = [1 / 6, 1 / 5, 1 / 6, 1 / 6, 1 / 6, 1 / 5, 1 / 6, 1 / 6, 1 / 3, 1 / 3]
    assert [st.weight for st in s.subtasks] == want
    assert np.array_equal(s.model.mix, want)


def test_base_law_mix_is_checked(config_dir):
    from stl_pi2_ros.scenario import yaml12

    d = yaml12.load_file(config_dir / "consensus.yaml")
    assert [st.weight for st in Scenario.from_dict(d).subtasks] == [1 / 7] * 7   # default
    d["base_law"]["mix"] = "per_robot"
    # robots 1 and 2 take part in five subtasks each: every beta_i is 1/5
    assert [st.weight for st in Scenario.from_dict(d).subtasks] == [1 / 5] * 7
    d["base_law"]["mix"] = "global"
    with pytest.raises(ConfigError, match="base_law.mix = 'global'"):
        Scenario.from_dict(d)
    d["base_law"]["mix"] = "per_robot"
    for t in d["task"]:
        t["weight"] = 1 / 7
    with pytest.raises(ConfigError, match="task\\[\\*\\].weight"):
        Scenario.from_dict(d)


def test_ring_counts_for_hand_checked_sizes():
    # a goal and an obstacle per robot, a pair per ring neighbour: 3 M from three robots on
    # (two robots are one pair, one robot none)
    assert len(built(1, "ring").subtasks) == 2
    assert len(built(2, "ring").subtasks) == 5
    for M in (3, 4, 12, 48):
        assert len(built(M, "ring").subtasks) == 3 * M
    s = built(4, "ring")
    assert s.subtask_names[8:] == ("r1_r2_apart", "r2_r3_apart", "r3_r4_apart", "r4_r1_apart")
    # the consensus drift runs on the ring graph: robot 1's row pulls towards robots 2 and 4
    F = s.model.F
    assert F[0, 2] > 0 and F[0, 6] > 0 and F[0, 4] == 0


@pytest.mark.parametrize("M", [4, 10, 12, 48])
def test_ring_geometry_by_hand(M):
    """Starts evenly on the circle (radius 1.5 m, or RING_SPACING between neighbours once that
    circle is larger: 1 / (2 sin(pi / M)), from M = 10), each goal RING_ARC further along it,
    the obstacle's edge RING_CLEARANCE inside it.
    """
    s = built(M, "ring")
    radius = max(1.5, RING_SPACING / (2 * math.sin(math.pi / M)))
    p = s.x0.reshape(M, 2)
    assert np.allclose(np.linalg.norm(p, axis=1), radius, atol=1e-9)
    step = np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1)
    assert np.allclose(step, 2 * radius * math.sin(math.pi / M), atol=1e-9)
    if M >= 10:
        assert np.allclose(step, RING_SPACING, atol=1e-9)
    for i in range(M):
        goal = s.subtasks[i].formula.psi.predicates[0]
        g = np.array(goal.center)
        assert math.isclose(np.linalg.norm(g), radius, abs_tol=1e-9)
        # the angle from the start to the goal is the arc over the radius, counter-clockwise
        turn = math.atan2(p[i, 0] * g[1] - p[i, 1] * g[0], p[i] @ g)
        assert math.isclose(turn, RING_ARC / radius, abs_tol=1e-9)
        avoid = s.subtasks[M + i].formula.psi.predicates[0]
        assert math.isclose(avoid.radius, radius - RING_CLEARANCE, abs_tol=1e-12)
        assert np.array_equal(avoid.center, [0.0, 0.0])
    apart = s.subtasks[2 * M].formula.psi.predicates[0]
    assert apart.kind == "norm_ge" and math.isclose(apart.radius, RING_GAP)
    assert apart.weights[:4] == (1.0, -1.0, 0.0, 0.0)


def test_ring_base_law_alone_meets_rho_min_with_the_per_robot_mix_not_with_the_papers():
    """docs/scaling.md: with ``mix: per_robot`` the base law alone holds the ring at every
    size measured; with the paper's ``beta_i = 1/M`` its goal pull shrinks with M and the goals
    are missed, as in the issue's table (docs/decisions.md §22).
    """
    for M in (3, 12):
        d = generate("ring", M)
        s = Scenario.from_dict(d)
        assert s.task.robustness(s.rollout()[0]) >= s.rho_min
        d["base_law"]["mix"] = "uniform"
        s = Scenario.from_dict(d)
        assert s.task.robustness(s.rollout()[0]) < 0
