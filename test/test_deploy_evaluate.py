"""``evaluate`` under deployment conditions: a hand-checkable case, bit equality with the
nominal evaluation, and the CLI's options and one-line errors.
"""

import json

import numpy as np
import pytest

from stl_pi2_ros import evaluate, load_scenario, train
from stl_pi2_ros.cli import deployment_conditions, main
from stl_pi2_ros.core.conditions import Conditions
from stl_pi2_ros.core.streams import evaluation_offset_rng, evaluation_rng
from stl_pi2_ros.scenario.loader import Scenario
from stl_pi2_ros.training.deployment import always_at_start

# one robot that does not move (no base law, theta = 0, no drift): its robustness is that of
# its drawn start, which the test computes by hand
STILL = {
    "name": "still", "dt": 0.1, "horizon": 1.0, "robots": ["r1"], "initial_state": [[0.0, 0.0]],
    "dynamics": {"coupling": 0.0, "graph": "none"}, "rho_min": 0.1,
    "task": [
        {"name": "stay", "temporal": "G[0,inf]",
         "psi": [{"type": "point", "robot": 1, "op": "within", "center": [0.0, 0.0],
                  "radius": 0.45}],
         "funnel": {"rho_max": 0.45, "gamma_0": 0.1, "gamma_inf": 0.1},
         "transform": {"beta": 0.2, "B": 2.0, "xi_c": 0.8}},
        {"name": "near", "temporal": "F[0,1]",
         "psi": [{"type": "point", "robot": 1, "op": "within", "center": [0.3, 0.0],
                  "radius": 0.5}],
         "funnel": {"rho_max": 0.5, "gamma_0": -1.0, "gamma_inf": 0.1},
         "transform": {"beta": 0.2, "B": 2.0, "xi_c": 0.8}},
        {"name": "later", "temporal": "G[0.5,1]",
         "psi": [{"type": "point", "robot": 1, "op": "within", "center": [0.0, 0.0],
                  "radius": 0.05}],
         "funnel": {"rho_max": 0.05, "gamma_0": -1.0, "gamma_inf": -1.0},
         "transform": {"beta": 0.2, "B": 2.0, "xi_c": 0.8}}],
    "cost": {"name": "energy"}, "base_law": {"type": "none"},
    "deployment": {"start_offset": 0.5}}


def test_hand_checkable_case():
    s = Scenario.from_dict(json.loads(json.dumps(STILL)))
    # only G[0, b] subtasks are required at t = 0
    np.testing.assert_array_equal(always_at_start(s), [0])
    runs = 400
    res = evaluate(s, np.zeros((s.T, s.m)), runs=runs, seed=4, conditions=s.deployment)
    rng = evaluation_offset_rng(4)
    U, V = rng.random((runs, 1)), rng.random((runs, 1))
    r, a = 0.5 * np.sqrt(U[:, 0]), 2 * np.pi * V[:, 0]
    p = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    stay = 0.45 - np.hypot(p[:, 0], p[:, 1])
    near = 0.5 - np.hypot(p[:, 0] - 0.3, p[:, 1])
    later = 0.05 - np.hypot(p[:, 0], p[:, 1])
    ok = stay >= 0
    rho = np.minimum(np.minimum(stay, near), later)[ok]
    assert res["infeasible_at_start"] == int((~ok).sum()) > 0
    assert res["infeasible_runs"] == np.flatnonzero(~ok).tolist()
    np.testing.assert_allclose(res["robustness"], np.minimum(np.minimum(stay, near), later),
                               atol=1e-12)
    assert res["share_rho_min"] == pytest.approx(np.mean(rho >= 0.1))
    assert res["share_satisfied"] == pytest.approx(np.mean(rho >= 0))
    q = np.quantile(rho, [0.05, 0.5, 0.95])
    assert [res["rho_quantiles"][k] for k in ("q05", "q50", "q95")] == pytest.approx(q, abs=1e-12)
    fails = {"stay": np.sum(stay[ok] < 0.1), "near": np.sum(near[ok] < 0.1),
             "later": np.sum(later[ok] < 0.1)}
    assert res["subtask_failures"] == fails
    assert res["worst_subtask"] == "later"               # 0.05 - |p| < 0.1 always
    assert res["cost_mean"] == 0.0 and res["cost_std"] == 0.0
    assert res["conditions"] == {"latency": 0.0, "noise_std": 0.0, "start_offset": 0.5}


def test_nominal_conditions_give_todays_evaluation_bitwise(navigation_noisy):
    s = navigation_noisy
    theta = np.random.default_rng(0).normal(scale=1e-3, size=(s.T, s.m))
    res = evaluate(s, theta, runs=7, seed=3)
    # today's evaluate, spelled out
    x, u = s.rollout(np.broadcast_to(theta, (7,) + theta.shape), rng=evaluation_rng(3))
    rho_psi = s.task.psi_robustness(x)
    rho = s.task.robustness(rho_psi=rho_psi)
    C = s.cost(x, u, rho_psi=rho_psi)
    assert res["cost"] == C.tolist() and res["robustness"] == rho.tolist()
    assert res["cost_mean"] == float(C.mean()) and res["robustness_std"] == float(rho.std())
    assert res["satisfied_frac"] == float(np.mean(rho >= s.rho_min)) == res["share_rho_min"]
    # the same conditions given explicitly (latency 0, no offset): the same bits
    res2 = evaluate(s, theta, runs=7, seed=3, conditions=Conditions(noise_std=0.2))
    assert res2["robustness"] == res["robustness"] and res2["cost"] == res["cost"]


def test_latency_evaluation_matches_the_step_loop(navigation):
    import reference_deployment
    s = navigation
    theta = np.random.default_rng(1).normal(scale=1e-2, size=(s.T, s.m))
    c = Conditions(latency=0.1, noise_std=0.2, start_offset=0.1)
    res = evaluate(s, theta, runs=5, seed=2, conditions=c, trajectories=True)
    noise = c.noise(evaluation_rng(2), 5, s.T, s.R)
    x0 = s.x0 + c.offsets(evaluation_offset_rng(2), 5, s.R)
    kff = np.cumsum(np.broadcast_to(theta, (5,) + theta.shape), axis=1)
    xr, _ = reference_deployment.rollout(s.model, kff, noise, x0, 2, s.base_law.code)
    np.testing.assert_array_equal(res["x"], xr)
    assert res["latency_steps"] == 2


@pytest.fixture(scope="module")
def nav_run(tmp_path_factory, config_dir):
    out = tmp_path_factory.mktemp("nav") / "run"
    assert main(["train", str(config_dir / "navigation.yaml"), "--iterations", "2",
                 "--samples", "4", "--out", str(out), "--quiet"]) == 0
    return out


def test_cli_options_and_json(nav_run, capsys):
    capsys.readouterr()
    assert main(["evaluate", str(nav_run), "--runs", "50", "--latency", "0.05", "--noise", "0.1",
                 "--start-offset", "0.02"]) == 0
    text = capsys.readouterr().out
    ev = json.loads((nav_run / "evaluation.json").read_text())
    assert ev["conditions"] == {"latency": 0.05, "noise_std": 0.1, "start_offset": 0.02}
    for key in ("share_rho_min", "share_satisfied", "rho_quantiles", "cost_mean", "cost_std",
                "infeasible_at_start", "worst_subtask", "runs", "robustness_mean",
                "satisfied_frac", "cost", "robustness"):
        assert key in ev
    assert "share_rho_min" in text and "worst_subtask" in text and "(1 steps)" in text
    assert f"q50 {ev['rho_quantiles']['q50']:.4f}" in text


def test_cli_errors_are_one_line(nav_run, capsys):
    for argv, msg in (
            (["--latency", "0.07"], "--latency 0.07: deployment.latency = 0.07 s: expected a "
                                    "whole number of steps"),
            (["--noise", "-1"], "--noise -1: deployment.noise_std = -1"),
            (["--noise", "[0.1, 0.2]"], "--noise [0.1, 0.2]: deployment.noise_std"),
            (["--start-offset", "far"], "--start-offset far: deployment.start_offset = 'far'"),
            (["--deployment"], "--deployment: the scenario"),
            (["--runs", "0"], "--runs 0: expected an integer >= 1")):
        capsys.readouterr()
        assert main(["evaluate", str(nav_run)] + argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and msg in err, err


def test_deployment_flag_takes_the_section_and_flags_replace_values(config_dir):
    s = load_scenario(config_dir / "navigation.yaml")
    assert deployment_conditions(s) is None
    assert deployment_conditions(s, latency="0.1") == Conditions(latency=0.1)
    d = Scenario.from_dict(dict(json.loads(json.dumps(STILL)), deployment={
        "latency": 0.2, "noise_std": 0.1, "start_offset": 0.3}))
    assert deployment_conditions(d, deployment=True) == Conditions(0.2, 0.1, 0.3)
    assert deployment_conditions(d, deployment=True, noise="0") == Conditions(0.2, 0.0, 0.3)


def test_a_judge_scenario_scores_the_runs_with_its_rho_min():
    two = dict(json.loads(json.dumps(STILL)))
    two["task"] = two["task"][:2]
    s = Scenario.from_dict(two)
    judge = Scenario.from_dict(dict(json.loads(json.dumps(two)), rho_min=0.2))
    theta = np.zeros((s.T, s.m))
    a = evaluate(s, theta, runs=200, seed=1, conditions=s.deployment)
    b = evaluate(s, theta, runs=200, seed=1, conditions=s.deployment, judge=judge)
    assert a["robustness"] == b["robustness"]                # the same rollouts and task
    rho = np.array(b["robustness"])[[i for i in range(200) if i not in b["infeasible_runs"]]]
    assert b["share_rho_min"] == pytest.approx(np.mean(rho >= 0.2))
    assert a["share_rho_min"] == pytest.approx(np.mean(rho >= 0.1))
    assert a["share_rho_min"] > b["share_rho_min"] > 0
    with pytest.raises(Exception, match="another task"):
        evaluate(s, theta, runs=2, judge=Scenario.from_dict(json.loads(json.dumps(STILL))))
