"""Scenario files: the shipped ones match the paper; bad input is named precisely."""

import copy
import math

import numpy as np
import io

import pytest

from stl_pi2_ros import ConfigError, load_scenario
from stl_pi2_ros.scenario import yaml12


def test_consensus_matches_the_paper(consensus):
    s = consensus
    assert (s.dt, s.T, s.R, s.rho_min) == (0.01, 1000, 3, 0.02)
    np.testing.assert_array_equal(s.x0, [3.0, 0.8, 2.0, 0.8, 1.2, 0.7])
    assert s.coupling == 0.1 and s.graph == "complete"
    assert [f.funnel.rho_max for f in s.subtasks] == [0.1, 0.1, 0.1, 0.1, 1.0, 1.0, 0.1]
    assert [f.funnel.gamma_0 for f in s.subtasks] == [-4.0, -4.0, 0.02, 0.02, 0.02, 0.02, -2.0]
    assert all(f.funnel.gamma_inf == 0.02 for f in s.subtasks)
    assert [f.transform.beta for f in s.subtasks] == [2, 2, 0.2, 0.2, 0.2, 0.2, 1]
    assert all(f.transform.B == 6 for f in s.subtasks)
    assert [f.transform.xi_c for f in s.subtasks] == [0.5, 0.5, 0.8, 0.8, 0.8, 0.8, 0.8]
    assert [f.funnel.t_c for f in s.subtasks][:2] == [7.0, 7.0] and s.subtasks[6].funnel.t_c == 3.0
    assert all(f.weight == pytest.approx(1 / 7) for f in s.subtasks)
    p = s.pi2
    assert (p.iterations, p.samples, p.elite, p.h, p.cov_init,
            p.cov_min) == (50, 100, 80, 10, 2e-4, 2e-7)
    assert (p.lam_schedule, p.lam_start, p.lam_end) == ("log", 2.0, 1e4)
    assert s.cost_name == "energy"
    assert s.subtasks[0].formula.text == "F[0,7] G[0,inf] (|p1 - (2.0, 4.2)| <= 0.1)"
    assert s.subtasks[6].formula.text == "F[0,3] G[0,inf] (|p3 - (p1 + p2)/2| <= 0.1)"
    assert s.subtasks[3].formula.text == "G[0,inf] (|p1 - p2| >= 0.9)"


def test_navigation_files_match_the_paper(navigation, navigation_noisy):
    for s in (navigation, navigation_noisy):
        assert (s.dt, s.T, s.rho_min) == (0.05, 200, 0.05)
        np.testing.assert_array_equal(s.x0, [3.0, 0.3])
        assert [f.funnel.rho_max for f in s.subtasks] == [0.2, 1.0]
        assert [f.funnel.gamma_0 for f in s.subtasks] == [-4.0, 0.05]
        assert [f.transform.beta for f in s.subtasks] == [0.8, 0.1]
        assert [f.transform.xi_c for f in s.subtasks] == [0.5, 0.8]
        assert s.cost_name == "time_to_reach" and s.cost_params == {"subtask": 1}
        assert s.pi2.cov_init == 2e-3 and s.pi2.cov_min == 2e-4
    p = navigation.pi2
    assert (p.iterations, p.elite, p.lam_schedule, p.lam_end,
            p.nesterov) == (25, 25, "log", 2000, True)
    p = navigation_noisy.pi2
    assert (p.iterations, p.elite, p.lam_schedule, p.lam_end,
            p.nesterov) == (50, 50, "linear", 5e4, False)
    assert navigation.has_noise is False and navigation_noisy.has_noise is True
    np.testing.assert_array_equal(navigation_noisy.noise_std, [0.2])


def dump(d) -> str:
    """YAML 1.2 text of a scenario mapping (ruamel's safe dumper: ``.inf``, ``.nan``)."""
    from ruamel.yaml import YAML

    out = io.StringIO()
    YAML(typ="safe", pure=True).dump(d, out)
    return out.getvalue()


def base(config_dir):
    return yaml12.load_file(config_dir / "consensus.yaml")


def edit(d, path, value):
    d = copy.deepcopy(d)
    cur = d
    for k in path[:-1]:
        cur = cur[k]
    if value is KeyError:
        del cur[path[-1]]
    else:
        cur[path[-1]] = value
    return d


@pytest.mark.parametrize("path, value, pattern", [
    (("colour",), "red", r"unknown key\(s\) \['colour'\]"),
    (("dt",), -0.01, r"dt = -0.01: expected a number > 0"),
    (("dt",), "fast", r"dt = 'fast': expected a finite number"),
    (("horizon",), 10.005, r"horizon = 10.005 must be a whole number of steps"),
    (("rho_min",), KeyError, r"missing key\(s\) \['rho_min'\]"),
    (("initial_state",), [[0, 0]], r"initial_state = .*expected 3 positions"),
    (("robots",), ["a", "a", "b"], r"robots = .*distinct names"),
    (("input_bound",), [1.0, 1.0], r"input_bound = .*expected one number or 3 numbers"),
    (("task", 0, "psi", 0, "robot"), 4,
     r"task\[0\]\.psi\[0\]\.robot = 4: expected a robot number in 1..3"),
    (("task", 0, "psi", 0, "op"), "inside",
     r"task\[0\]\.psi\[0\]\.op = 'inside': expected one of \['within', 'outside'\]"),
    (("task", 0, "psi", 0, "type"), "ellipse", r"task\[0\]\.psi\[0\]\.type = 'ellipse'"),
    (("task", 0, "temporal"), "F[0,7] F[0,1]", r"task\[0\]\.temporal: .*not of the form"),
    (("task", 0, "transform", "B"), 3.0,
     r"task\[0\]\.transform\.B = 3.0 must exceed beta / xi_c = 4"),
    (("task", 0, "funnel", "rho_max"), -5.0, r"task\[0\]\.funnel: rho_max = -5.0 must lie above"),
    (("task", 0, "funnel", "wide"), 1.0, r"task\[0\]\.funnel: unknown key\(s\) \['wide'\]"),
    (("cost", "name"), "fuel",
     r"cost.name = 'fuel': expected one of \['energy', 'time_to_reach'\]"),
    (("base_law", "type"), "mpc", r"base_law.type = 'mpc'"),
    (("pi2", "samples"), 0, r"pi2.samples = 0: expected an integer >= 1"),
    (("pi2", "lam", "schedule"), "cubic", r"pi2.lam_schedule = 'cubic'"),
    (("pi2", "elite"), 150.0, r"pi2.elite = 150.0: expected a percentage"),
    (("dynamics", "graph"), [[1, 5]], r"dynamics.graph edge \[1, 5\]"),
    (("task", 0, "weight"), 0.5, r"give a weight for every subtask or for none"),
    # every number is finite at load time (issue 9): .inf and .nan used to load
    (("initial_state", 0), [math.inf, 0.8],
     r"initial_state\[0\] = \[inf, 0.8\]: expected \[x, y\]"),
    (("initial_state", 1), [2.0, math.nan],
     r"initial_state\[1\] = \[2.0, nan\]: expected \[x, y\]"),
    (("task", 0, "psi", 0, "center"), [math.inf, 1.0], r"task\[0\]\.psi\[0\]\.center = \[inf"),
    (("dynamics", "coupling"), math.nan, r"dynamics.coupling = nan: expected a finite number"),
    (("pi2", "h"), math.inf, r"pi2.h = inf: expected a finite number"),
    (("pi2", "elite"), "abc", r"pi2.elite = 'abc': expected a finite number"),
    # a disc of radius 0 is refused here, by the rule the recorder's Disc uses (checks.radius)
    (("task", 0, "psi", 0, "radius"), 0,
     r"task\[0\]\.psi\[0\]\.radius = 0: expected a number > 0"),
    (("task", 6, "psi", 0, "radius"), 0.0,
     r"task\[6\]\.psi\[0\]\.radius = 0.0: expected a number > 0"),
    (("task", 1, "name"), "phi1", r"task\[1\]\.name = 'phi1': already the name of task\[0\]"),
    (("task", 1, "name"), "goal two", r"task\[1\]\.name = 'goal two': expected a name of letters"),
])
def test_config_errors_name_key_value_and_expectation(config_dir, tmp_path, path, value, pattern):
    d = edit(base(config_dir), path, value)
    f = tmp_path / "bad.yaml"
    f.write_text(dump(d))
    with pytest.raises(ConfigError, match=pattern):
        load_scenario(f)


def test_not_yaml_and_missing_file(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(f)
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="is a directory; expected a scenario YAML file"):
        load_scenario(tmp_path)
    f.write_bytes(b"\xff\xfe\x00bad")
    with pytest.raises(ConfigError, match="not a UTF-8 text file"):
        load_scenario(f)
    f.write_text("a: 1\na: 2\n")
    with pytest.raises(ConfigError, match="line 2, column 1: found duplicate key"):
        load_scenario(f)


@pytest.mark.parametrize("spelling", ["2e-7", "2.0e-7", "2E-7", "0.0000002"])
def test_numbers_follow_yaml_1_2(config_dir, tmp_path, spelling):
    """``2e-7`` is a float in YAML 1.2 (PyYAML's YAML 1.1 reads it as a string)."""
    text = (config_dir / "consensus.yaml").read_text()
    assert "cov_min: 2.0e-7" in text
    f = tmp_path / "s.yaml"
    f.write_text(text.replace("cov_min: 2.0e-7", f"cov_min: {spelling}"))
    assert load_scenario(f).pi2.cov_min == 2e-7
    f.write_text(text.replace("nesterov: false", "nesterov: no"))
    with pytest.raises(ConfigError, match="pi2.nesterov = 'no': expected true or false"):
        load_scenario(f)                        # YAML 1.2: 'no' is a string, not a bool


def test_subtask_names_are_kept(config_dir, tmp_path, consensus):
    assert consensus.subtask_names == tuple(f"phi{i}" for i in range(1, 8))
    d = base(config_dir)
    d["task"][0]["name"] = "goal_1"
    del d["task"][1]["name"]                    # unnamed: phi<i> of its position
    f = tmp_path / "named.yaml"
    f.write_text(dump(d))
    assert load_scenario(f).subtask_names == ("goal_1", "phi2", "phi3", "phi4", "phi5",
                                              "phi6", "phi7")


NEW_TASK = """
name: corridor
dt: 0.02
horizon: 6.0
robots: [a, b]
initial_state: [[0.0, 0.0], [0.0, 1.0]]
input_bound: [1.0, 0.5]
process_noise: {std: [0.0, 0.1]}
rho_min: 0.01
task:
  - temporal: "F[0,5]"
    psi:
      - {type: halfplane, robot: 1, normal: [1.0, 0.0], offset: 2.0}
      - {type: centroid, robot: 2, others: [1], op: outside, radius: 0.3}
    funnel: {rho_max: 1.0, gamma_0: -3.0, gamma_inf: rho_min}
    transform: {beta: 0.5, B: 2.0, xi_c: 0.5}
  - temporal: "G[0,inf]"
    psi: {type: pair, robots: [1, 2], op: at_most, distance: 2.0}
    funnel: {rho_max: 2.0, gamma_0: rho_min, gamma_inf: rho_min}
    transform: {beta: 0.2, B: 2.0, xi_c: 0.8}
cost: {name: time_to_reach, subtask: 1}
pi2: {iterations: 2, samples: 4}
"""


def test_a_new_task_needs_only_a_yaml_file(tmp_path):
    f = tmp_path / "corridor.yaml"
    f.write_text(NEW_TASK)
    s = load_scenario(f)
    assert s.stl == ("(F[0,5] (1.0*p1.x + 0.0*p1.y >= 2.0) & (|p2 - p1| >= 0.3)) & "
                     "(G[0,inf] (|p1 - p2| <= 2.0))")
    assert s.subtasks[0].funnel.t_c == 5.0          # default: the eventually deadline
    assert s.subtasks[1].funnel.t_c == 6.0          # default: the horizon
    np.testing.assert_array_equal(s.noise_std, [0.0, 0.1])
    x, u = s.rollout(batch=2, rng=np.random.default_rng(0))
    assert x.shape == (2, 301, 4)
    assert np.hypot(u[..., 2], u[..., 3]).max() <= 0.5 + 1e-12
    from stl_pi2_ros import train
    r = train(s, seed=1)
    assert len(r.history) == 3 and math.isfinite(r.final["cost"])


def test_scenario_is_frozen(consensus):
    with pytest.raises(Exception):
        consensus.dt = 0.1


def test_subtask_weights_must_sum_to_one(config_dir, tmp_path):
    d = base(config_dir)
    for t in d["task"]:
        t["weight"] = 0.2
    f = tmp_path / "w.yaml"
    f.write_text(dump(d))
    with pytest.raises(ConfigError, match="sum to 1.4"):
        load_scenario(f)
    for t, w in zip(d["task"], [0.4, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]):
        t["weight"] = w
    f.write_text(dump(d))
    assert [s.weight for s in load_scenario(f).subtasks][0] == 0.4


# ----- random mutations of the shipped files: only ConfigError escapes ----------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from conftest import ROOT  # noqa: E402

#: The shipped scenario files' texts, read once (a strategy must not depend on outside state).
SHIPPED = {name: (ROOT / "config" / name).read_text()
           for name in ("consensus.yaml", "navigation.yaml", "navigation_noisy.yaml")}
_PARSED: dict = {}

_scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10 ** 30, 10 ** 30),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
    st.sampled_from(["rho_min", "inf", "F[0,7]", "G[0,inf]", "point", "within", "log",
                     "complete", "energy", "ppc", "phi1", "robot1"]))
_values = st.recursive(_scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=3)),
    max_leaves=8)


def _paths(d, prefix=()):
    yield prefix
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        yield from _paths(v, prefix + (k,))


@st.composite
def _mutated(draw):
    import ruamel.yaml

    from stl_pi2_ros.scenario.yaml12 import load
    name = draw(st.sampled_from(sorted(SHIPPED)))
    text = SHIPPED[name]
    how = draw(st.sampled_from(["replace", "delete", "add", "text"]))
    if how == "text":                           # damage the text itself
        i = draw(st.integers(0, len(text)))
        j = draw(st.integers(i, min(len(text), i + 20)))
        return text[:i] + draw(st.text(max_size=10)) + text[j:]
    if name not in _PARSED:
        _PARSED[name] = load(text, name)
    d = copy.deepcopy(_PARSED[name])
    paths = [p for p in _paths(d) if p]
    path = draw(st.sampled_from(paths))
    parent = d
    for k in path[:-1]:
        parent = parent[k]
    if how == "replace":
        parent[path[-1]] = draw(_values)
    elif how == "delete":
        del parent[path[-1]]
    elif isinstance(parent, dict):
        parent[draw(st.text(max_size=8))] = draw(_values)
    else:
        parent.append(draw(_values))
    y = ruamel.yaml.YAML(typ="safe", pure=True)
    import io
    buf = io.StringIO()
    y.dump(d, buf)
    return buf.getvalue()


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=_mutated())
def test_mutated_shipped_scenarios_raise_only_config_error(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("mut") / "s.yaml"
    f.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        s = load_scenario(f)
    except ConfigError:
        return
    assert s.T >= 1 and np.all(np.isfinite(s.x0))


def test_reads_psi_lists_exactly_the_costs_that_read_it(consensus, navigation):
    """``READS_PSI`` names exactly the costs that read ``rho_psi``.

    A cost outside it gives the same with ``rho_psi=None``; one inside fails without it (so a
    new cost that reads it cannot be left out), and ``Scenario.cost`` computes ``rho_psi``
    only for those.
    """
    from stl_pi2_ros.core.costs import COSTS, READS_PSI
    rng = np.random.default_rng(4)
    for s in (consensus, navigation):
        x = s.x0 + np.cumsum(rng.normal(0, 0.02, (3, s.T + 1, s.n)), axis=1)
        u = rng.normal(0, 0.3, (3, s.T, s.m))
        rho_psi = s.task.psi_robustness(x)
        for name, (fn, params) in COSTS.items():
            kw = dict(dt=s.dt, rho_min=s.rho_min, **params)
            full = fn(x, u, rho_psi=rho_psi, **kw)
            if name in READS_PSI:
                with pytest.raises((IndexError, TypeError, ValueError)):
                    fn(x, u, rho_psi=None, **kw)
            else:
                np.testing.assert_array_equal(fn(x, u, rho_psi=None, **kw), full)
        assert s.cost_reads_psi == (s.cost_name in READS_PSI)
        np.testing.assert_array_equal(s.cost(x, u), s.cost(x, u, rho_psi=rho_psi))
    assert consensus.cost_reads_psi is False and navigation.cost_reads_psi is True
