"""``stl-pi2 experiment``: parsing and validation, statistics, resumable sweeps, smoke runs.

The smoke runs use ``--quick`` (K = 3, N = N/10) with 2 seeds in this process (``jobs=1``, so
that the calls can be counted); one test runs the local process pool with 2 jobs and checks
it gives the same records. The full experiments are benchmarks (docs/results.md).
"""

import csv
import json

import numpy as np
import pytest

from stl_pi2_ros.cli import main
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.scenario import yaml12
from stl_pi2_ros.experiments import EXPERIMENTS, NAMES, run_experiment, sweep
from stl_pi2_ros.experiments.figures import two_std_ellipses
from stl_pi2_ros.experiments.spec import (Variant, build_specs, load_variants_file, parse_jobs,
                                          parse_seeds, parse_variant)
from stl_pi2_ros.experiments.tables import (SUMMARY_COLUMNS, iterations_until, seed_text,
                                            summary_row)


# ----- parsing -----------------------------------------------------------------------------
def test_seeds_and_jobs():
    assert parse_seeds("0-9") == list(range(10))
    assert parse_seeds("3") == [3]
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("4-5, 0-1,5") == [0, 1, 4, 5]
    for bad in ("9-0", "a", "1-", "-3", ""):
        with pytest.raises(ConfigError, match="--seeds"):
            parse_seeds(bad)
    assert parse_jobs(None) is None and parse_jobs("3") == 3
    for bad in ("0", "-1", "two"):
        with pytest.raises(ConfigError, match="--jobs"):
            parse_jobs(bad)


def test_variant_syntax(tmp_path):
    v = parse_variant("fast:nesterov=true,cov_min=2e-5,samples=20,lam_schedule=linear")
    assert v.name == "fast"
    # 2e-5 is a string to YAML 1.1; here it is the number
    assert v.overrides == {"nesterov": True, "cov_min": 2e-5, "samples": 20,
                           "lam_schedule": "linear"}
    assert parse_variant("b:x=[1, 2],y=3").overrides == {"x": [1, 2], "y": 3}
    assert parse_variant("lin").overrides == {"base_law": "lin"}
    assert parse_variant("plain:").overrides == {}
    with pytest.raises(ConfigError, match="unknown variant 'fancy'"):
        parse_variant("fancy")
    with pytest.raises(ConfigError, match="not KEY=VALUE"):
        parse_variant("a:nesterov")
    with pytest.raises(ConfigError, match="variant name"):
        parse_variant("a/b:h=1")
    f = tmp_path / "v.yaml"
    f.write_text("plain: {}\nlin: {base_law: lin}\nwide: {cov_init: 2.0e-3, iterations: 5}\n")
    assert [(v.name, v.overrides) for v in load_variants_file(f)] == [
        ("plain", {}), ("lin", {"base_law": "lin"}), ("wide", {"cov_init": 2e-3, "iterations": 5})]
    j = tmp_path / "v.json"
    j.write_text(json.dumps({"a": {"h": 5.0}}))
    assert load_variants_file(j)[0].overrides == {"h": 5.0}
    j.write_text("[1, 2]")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_variants_file(j)


def test_yaml_1_2_values_mean_the_same_to_train_and_experiment(config_dir, tmp_path):
    """``off``, ``yes`` and ``2e-7`` (YAML 1.1: False, True and a string) read alike everywhere.

    ``train`` reads the scenario with ``load_scenario`` and ``--set`` with ``cli._parse_set``;
    ``experiment`` reads the scenario in ``build_specs``/``compute_run`` and its overrides in
    ``--variant`` and ``--variants``. All go through ``scenario/yaml12.py``.
    """
    from stl_pi2_ros import load_scenario
    from stl_pi2_ros.cli import _parse_set
    from stl_pi2_ros.experiments.spec import canonical_scenario
    from stl_pi2_ros.scenario.loader import Scenario
    from stl_pi2_ros.training.runner import Trainer

    text = (config_dir / "consensus.yaml").read_text()
    assert "cov_min: 2.0e-7" in text
    f = tmp_path / "c.yaml"
    f.write_text(text.replace("cov_min: 2.0e-7", "cov_min: 2e-7\n  funnel_adapt: off"))
    by_train = load_scenario(f).pi2
    by_experiment = Scenario.from_dict(canonical_scenario(f.read_text(), f)).pi2
    assert by_train == by_experiment
    assert (by_train.cov_min, by_train.funnel_adapt) == (2e-7, "off")
    assert isinstance(by_train.cov_min, float)

    given = {"funnel_adapt": "off", "cov_min": 2e-7, "lam_schedule": "linear"}
    assert _parse_set(["funnel_adapt=off", "cov_min=2e-7", "lam_schedule=linear"]) == given
    assert parse_variant("v:funnel_adapt=off,cov_min=2e-7,lam_schedule=linear").overrides == given
    v = tmp_path / "v.yaml"
    v.write_text("v: {funnel_adapt: off, cov_min: 2e-7, lam_schedule: linear}\n")
    assert load_variants_file(v)[0].overrides == given
    # the values equal the scenario's own, of the same type: no override, no other run key
    spec, = build_specs(f, [Variant("v", {"funnel_adapt": "off", "cov_min": 2e-7})], [0])
    assert spec.settings == {}
    assert spec.key == build_specs(f, [Variant("plain", {})], [0])[0].key

    # 'yes' is a string in YAML 1.2: refused the same way by both, naming the key
    assert _parse_set(["nesterov=yes"]) == parse_variant("v:nesterov=yes").overrides \
        == {"nesterov": "yes"}
    s = load_scenario(f)
    with pytest.raises(ConfigError, match=r"pi2.nesterov = 'yes': expected true or false"):
        Trainer(s, **_parse_set(["nesterov=yes"]))
    with pytest.raises(ConfigError, match=r"variant 'v': pi2.nesterov = 'yes'"):
        build_specs(f, [parse_variant("v:nesterov=yes")], [0])


def test_run_keys_follow_scenario_content_and_overrides(config_dir, tmp_path):
    nav = config_dir / "navigation.yaml"
    same = [Variant("a", {}), Variant("b", {"base_law": "ppc", "samples": 100}),
            Variant("c", {"samples": 50}), Variant("d", {"base_law": "lin"})]
    a, b, c, d = (s.key for s in build_specs(nav, same, [0]))
    assert a == b                       # the scenario's own law and N: one run
    assert len({a, c, d}) == 3
    assert a.startswith("navigation-ppc-s0-") and d.startswith("navigation-lin-s0-")
    copy = tmp_path / "nav.yaml"
    copy.write_text("# a comment does not change the key\n" + nav.read_text())
    assert build_specs(copy, same[:1], [0])[0].key == a
    copy.write_text(nav.read_text().replace("rho_min: 0.05", "rho_min: 0.04"))
    assert build_specs(copy, same[:1], [0])[0].key != a
    assert build_specs(nav, same[:1], [1])[0].key != a
    # --set (common) reaches every variant; a variant's own value wins
    both = build_specs(nav, [Variant("a", {}), Variant("b", {"samples": 20})], [0],
                       common={"samples": 50, "nesterov": False})
    assert [s.settings for s in both] == [{"nesterov": False, "samples": 50},
                                          {"nesterov": False, "samples": 20}]
    with pytest.raises(ConfigError, match="variant 'x': unknown PI2 setting.*'bogus'"):
        build_specs(nav, [Variant("x", {"bogus": 1})], [0])
    with pytest.raises(ConfigError, match="variant 'y': pi2.samples = 1"):
        build_specs(nav, [Variant("y", {"samples": 1})], [0])
    with pytest.raises(ConfigError, match="variant 'z': base_law = 'pid'"):
        build_specs(nav, [Variant("z", {"base_law": "pid"})], [0])


# ----- statistics and figures --------------------------------------------------------------
def test_iterations_until():
    assert iterations_until([5.0, 4.0, 5.0, 4.4, 4.5], 4.5) == 3     # stays from 3 on
    assert iterations_until([4.0, 4.1], 4.5) == 0
    assert iterations_until([5.0, 4.0, 4.6], 4.5) is None            # left it at the end
    assert iterations_until([0.0, 0.06, 0.04, 0.05], 0.05, above=True) == 3
    assert iterations_until([0.0, np.nan, 0.06], 0.05, above=True) == 2
    assert seed_text([5, 0, 1, 2, 7, 8]) == "0-2,5,7-8"


def _record(seed, costs, rhos, law="ppc"):
    return {"seed": seed, "base_law": law, "rho_min": 0.05, "K": len(costs) - 1, "N": 4,
            "wall_s": 1.0, "history": [{"cost": c, "robustness": r} for c, r in zip(costs, rhos)]}


def test_summary_row_by_hand():
    recs = [_record(0, [6.0, 5.0, 4.0], [0.0, 0.04, 0.06]),
            _record(1, [6.0, 4.0, 4.2], [0.0, 0.06, 0.04]),
            _record(2, [6.0, 4.6, 4.6], [0.0, 0.06, 0.07])]
    r = summary_row("nav", "v", recs, cost_target=4.5)
    assert list(r) == SUMMARY_COLUMNS
    assert r["cost_median"] == 4.2 and r["cost_min"] == 4.0 and r["cost_max"] == 4.6
    assert r["cost_mean"] == pytest.approx(12.8 / 3)
    assert r["rho_median"] == 0.06 and r["rho_min_seed"] == 0.04
    assert r["share_rho_min"] == pytest.approx(2 / 3)
    # mean cost per iteration: 6, 4.533, 4.267 -> at or below 4.5 from iteration 2
    assert r["iters_to_cost_target"] == 2
    # mean rho: 0, 0.0533, 0.0567 -> from iteration 1
    assert r["iters_to_rho_min"] == 1
    assert r["rollouts"] == 2 * 4 and r["seeds"] == "0-2"


def test_two_std_ellipses_of_a_known_spread():
    # 4 runs, 1 robot, 2 times; at t = 1 the points (+-1, 0), (0, +-2): std 0.707 along x and
    # 1.414 along y, so the 2-std ellipse has full axes 4 * std: 2.83 (x) and 5.66 (y)
    xs = np.zeros((4, 2, 2))
    xs[:, 1] = [[1, 0], [-1, 0], [0, 2], [0, -2]]
    xs[:, 1] += [3.0, 1.0]
    e = two_std_ellipses(xs)
    assert len(e) == 2
    assert e[1].center == pytest.approx((3.0, 1.0))
    assert e[1].width == pytest.approx(4 * np.sqrt(2.0))        # the major axis, along y
    assert e[1].height == pytest.approx(4 * np.sqrt(0.5))
    assert abs(abs(e[1].angle) - 90) < 1e-9
    assert e[0].width == 0 and e[0].height == 0


# ----- sweeps ------------------------------------------------------------------------------
@pytest.fixture
def counted(monkeypatch):
    """Count the training runs a sweep makes in this process."""
    calls = []
    real = sweep.train

    def train(scenario, *, seed, **kw):
        calls.append(seed)
        return real(scenario, seed=seed, **kw)

    monkeypatch.setattr(sweep, "train", train)
    return calls


def test_rerun_computes_only_the_deleted_run(config_dir, tmp_path, counted):
    specs = build_specs(config_dir / "navigation.yaml",
                        [Variant("ppc", {}), Variant("lin", {"base_law": "lin"})], [0, 1],
                        quick=True)
    runs = tmp_path / "runs"
    first = sweep.run_sweep(specs, runs, jobs=1, quiet=True)
    assert len(counted) == 4 and len(first["computed"]) == 4 and not first["reused"]
    assert sorted(p.stem for p in runs.glob("*.json")) == sorted(s.key for s in specs)
    assert not list(runs.glob(".*tmp"))                 # no temporary file left behind
    victim = specs[2].key
    before = json.loads((runs / f"{victim}.json").read_text())
    (runs / f"{victim}.json").unlink()
    again = sweep.run_sweep(specs, runs, jobs=1, quiet=True)
    assert len(counted) == 5 and again["computed"] == [victim] and len(again["reused"]) == 3
    after = json.loads((runs / f"{victim}.json").read_text())
    assert after["theta"] == before["theta"] and after["final"] == before["final"]
    sweep.run_sweep(specs, runs, jobs=1, quiet=True)
    assert len(counted) == 5


def test_a_crashed_sweep_keeps_the_finished_runs(config_dir, tmp_path, monkeypatch):
    specs = build_specs(config_dir / "navigation.yaml", [Variant("ppc", {})], [0, 1, 2],
                        quick=True)
    real, calls = sweep.train, []

    def train(scenario, *, seed, **kw):
        calls.append(seed)
        if len(calls) == 3:
            raise KeyboardInterrupt                      # as a Ctrl-C in the third run
        return real(scenario, seed=seed, **kw)

    monkeypatch.setattr(sweep, "train", train)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(specs, tmp_path, jobs=1, quiet=True)
    assert sorted(p.stem for p in tmp_path.glob("*.json")) == sorted(s.key for s in specs[:2])
    res = sweep.run_sweep(specs, tmp_path, jobs=1, quiet=True)
    assert res["computed"] == [specs[2].key] and calls == [0, 1, 2, 2]


def test_process_pool_gives_the_same_records(config_dir, tmp_path):
    specs = build_specs(config_dir / "navigation.yaml", [Variant("ppc", {})], [0, 1], quick=True)
    pooled = sweep.run_sweep(specs, tmp_path / "pool", jobs=2, quiet=True)["records"]
    local = sweep.run_sweep(specs, tmp_path / "local", jobs=1, quiet=True)["records"]
    for s in specs:
        assert pooled[s.key]["theta"] == local[s.key]["theta"]
        assert pooled[s.key]["history"][-1]["cost"] == local[s.key]["history"][-1]["cost"]
    assert len(list((tmp_path / "pool").glob("*.json"))) == 2


def test_the_active_joblib_backend_runs_the_sweep(config_dir, tmp_path, counted):
    """No backend is named in the sweep, so joblib.parallel_config chooses it (Dask and Ray
    plug in the same way); here the threading backend, which runs in this process, so the
    calls are counted (a loky worker's would not be).
    """
    import joblib

    specs = build_specs(config_dir / "navigation.yaml", [Variant("ppc", {})], [0, 1], quick=True)
    with joblib.parallel_config(backend="threading"):
        res = sweep.run_sweep(specs, tmp_path, quiet=True)
    assert sorted(counted) == [0, 1] and len(res["computed"]) == 2


def test_one_thread_restores_numba_threads():
    import numba

    before = numba.get_num_threads()
    with sweep.one_thread():
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before


# ----- smoke runs of every experiment ------------------------------------------------------
EXPECTED = {
    "convergence": ({"summary", "curves", "convergence"}, {"convergence.png"}),
    "noise": ({"summary", "curves", "noise", "noise_per_seed"},
              {"noise_lin.png", "noise_ppc.png", "curves_navigation_noisy.png"}),
    "three-robots": ({"summary", "curves", "three_robots"},
                     {"trajectories_ppc.png", "trajectories_lin.png", "curves_consensus.png"}),
    "robustness": ({"summary", "curves", "robustness", "robustness_targets"},
                   {"rho_consensus_deploy.png", "rho_navigation_deploy.png",
                    "curves_consensus_deploy.png", "curves_navigation_deploy.png"}),
    "compare": ({"summary", "curves", "evaluation"},
                {"curves_navigation.png", "trajectories_navigation_default.png",
                 "trajectories_navigation_wide.png"}),
}


def _columns(path):
    with path.open() as f:
        return next(csv.reader(f))


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_quick_experiment_writes_tables_figures_and_resumes(name, config_dir, tmp_path, counted):
    kw = {}
    if name == "compare":
        kw = dict(scenarios=[config_dir / "navigation.yaml"],
                  variants=[Variant("default", {}), Variant("wide", {"cov_init": 4e-3})],
                  cost_target=4.5, eval_runs=3)
    out = tmp_path / name
    res = run_experiment(name, seeds=[0, 1], jobs=1, out=out, quick=True, **kw)
    n_runs = len(res["computed"])
    assert n_runs == len(counted) and n_runs >= 4 and not res["reused"]
    tables, figs = EXPECTED[name]
    assert {p.stem for p in (out / "tables").glob("*.csv")} == tables
    assert {p.stem for p in (out / "tables").glob("*.json")} == tables
    assert {p.name for p in (out / "figures").glob("*.png")} == figs
    assert all(p.stat().st_size > 10_000 for p in (out / "figures").glob("*.png"))
    assert _columns(out / "tables" / "summary.csv") == SUMMARY_COLUMNS
    rows = json.loads((out / "tables" / "summary.json").read_text())
    assert all(list(r) == SUMMARY_COLUMNS for r in rows)
    assert len(list((out / "runs").glob("*.json"))) == n_runs
    meta = json.loads((out / "experiment.json").read_text())
    assert meta["seeds"] == [0, 1] and meta["quick"] and len(meta["computed"]) == n_runs
    if name == "convergence":
        cols = _columns(out / "tables" / "convergence.csv")
        assert cols[:2] == ["setting", "value"]
        assert {"iters_to_cost_target", "iters_to_rho_min", "share_rho_min"} <= set(cols)
        assert len(rows) == 12 and n_runs == 24          # 6 settings x 2 laws, 2 seeds
    if name == "noise":
        cols = _columns(out / "tables" / "noise.csv")
        assert {"paper_cost_mean", "paper_rho_std",
                "first_cost_mean", "rho_std_median"} <= set(cols)
    if name == "three-robots":
        t = json.loads((out / "tables" / "three_robots.json").read_text())
        assert t[0]["rho_median"] == pytest.approx(-2.376, abs=1e-3)     # theta = 0
        assert [r["paper_cost"] for r in t] == [4.87, 8.01, 11.37]
        assert {"cost_median", "cost_min", "cost_max", "share_rho_min"} <= set(t[1])
    if name == "compare":
        ev = json.loads((out / "tables" / "evaluation.json").read_text())
        assert [(r["variant"], r["runs_per_seed"]) for r in ev] == [("default", 3), ("wide", 3)]
        assert all(r["cost_std_median"] == 0 for r in ev)       # no noise in this scenario
    if name == "robustness":
        t = json.loads((out / "tables" / "robustness.json").read_text())
        # consensus: none, latency, noise, offset, all; navigation: no latency; 5 policies, of
        # which robust shares its runs with deploy_trained (navigation), deploy_nominal
        # (consensus): 4 trainings per scenario and seed
        assert len(t) == 5 * 5 + 5 * 4 and n_runs == 2 * 4 * 2
        same = {(r["scenario"], r["condition"]): r for r in t if r["policy"] == "robust"}
        for r in t:
            twin = {"navigation_deploy": "deploy_trained", "consensus_deploy": "deploy_nominal"}
            if r["policy"] == twin[r["scenario"]]:
                assert {**r, "policy": "robust"} == same[(r["scenario"], r["condition"])]
        assert {r["condition"] for r in t} == {"nominal", "latency", "noise", "start_offset",
                                               "deployment"}
        assert all(r["runs_per_seed"] == 50 for r in t)
        targets = json.loads((out / "tables" / "robustness_targets.json").read_text())
        assert [r["scenario"] for r in targets] == ["navigation_deploy", "consensus_deploy"]
        rec = json.loads(next((out / "runs").glob("consensus_margin-*.json")).read_text())
        assert rec["rho_min"] == 0.04 and rec["deployment"]["deployment"]["conditions"] == {
            "latency": 0.05, "noise_std": 0.1, "start_offset": 0.02}
    # the second run reuses every run
    again = run_experiment(name, seeds=[0, 1], jobs=1, out=out, quick=True, **kw)
    assert not again["computed"] and len(again["reused"]) == n_runs and len(counted) == n_runs


# ----- the command line --------------------------------------------------------------------
def test_the_subcommand_knows_every_experiment():
    assert NAMES == tuple(EXPERIMENTS)


@pytest.mark.parametrize("argv, message", [
    (["experiment", "fig7"], "unknown experiment 'fig7'"),
    (["experiment", "noise", "--seeds", "9-0"], "--seeds '9-0'"),
    (["experiment", "noise", "--jobs", "0"], "--jobs '0'"),
    (["experiment", "compare", "{nav}", "--variant", "magic"], "unknown variant 'magic'"),
    (["experiment", "compare", "{nav}", "--variant", "v:bogus=1"],
     "variant 'v': unknown PI2 setting(s) ['bogus']"),
    (["experiment", "compare", "{nav}", "--set", "bogus=1"], "unknown PI2 setting(s) ['bogus']"),
    (["experiment", "compare"], "give at least one scenario file"),
    (["experiment", "compare", "missing.yaml"], "scenario file 'missing.yaml' does not exist"),
    (["experiment", "compare", "{nav}", "--variant", "a:", "--variant", "a:h=2"],
     "variant 'a' is given twice"),
    (["experiment", "noise", "{nav}"], "are for 'compare'"),
    (["experiment", "compare", "{nav}", "--eval-runs", "many"], "--eval-runs 'many'"),
    (["experiment", "compare", "{nav}", "--eval-runs", "-2"], "--eval-runs -2"),
    (["experiment", "compare", "{nav}", "--cost-target", "fast"], "--cost-target 'fast'"),
])
def test_bad_input_is_one_error_line(argv, message, config_dir, tmp_path, capsys):
    argv = [a.replace("{nav}", str(config_dir / "navigation.yaml")) for a in argv]
    assert main(argv + ["--out", str(tmp_path), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("stl-pi2: error: ") and message in err[0]
    assert not (tmp_path / "runs").exists()


def test_cli_compare_with_a_variants_file(config_dir, tmp_path, capsys):
    vf = tmp_path / "variants.yaml"
    vf.write_text("lin: {base_law: lin}\n")
    out = tmp_path / "out"
    assert main(["experiment", "compare", str(config_dir / "navigation.yaml"), "--variant", "ppc",
                 "--variants", str(vf), "--seeds", "0", "--quick", "--jobs", "1", "--quiet",
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| navigation | ppc | ppc |" in text and "| navigation | lin | lin |" in text
    assert "2 run(s) computed, 0 reused" in text
    assert {r["variant"] for r in json.loads((out / "tables" / "summary.json").read_text())} == {
        "ppc", "lin"}


# ----- robustness ----------------------------------------------------------------------------
def test_margin_text_replaces_rho_min_and_the_name(config_dir):
    from stl_pi2_ros.experiments.robustness import margin_text
    from stl_pi2_ros.scenario.loader import Scenario

    text = margin_text((config_dir / "consensus.yaml").read_text(), 0.04)
    s = Scenario.from_dict(yaml12.load(text, "test"))
    assert s.name == "consensus_margin" and s.rho_min == 0.04
    assert s.subtasks[2].funnel.gamma_0 == 0.04           # the funnels' rho_min follow


def test_condition_and_target_rows_by_hand():
    from stl_pi2_ros.experiments.robustness import condition_row, target_row

    def rec(seed, share, cost, worst):
        ev = {"runs": 10, "share_rho_min": share, "share_satisfied": 1.0, "cost_mean": cost,
              "cost_std": 0.1, "infeasible_at_start": seed, "worst_subtask": worst,
              "rho_quantiles": {"q05": 0.01 * seed, "q50": 0.02, "q95": 0.03}}
        return {"seed": seed, "rho_min": 0.02, "final": {"cost": 8.0 + seed},
                "deployment": {"deployment": ev}}

    recs = [rec(0, 0.9, 10.0, "phi4"), rec(1, 1.0, 9.0, None), rec(2, 0.96, 9.5, "phi4")]
    r = condition_row("s", "deployment", "robust", recs)
    assert (r["share_rho_min_median"], r["share_rho_min_min"], r["share_rho_min_max"]) == \
        (0.96, 0.9, 1.0)
    assert r["cost_mean_median"] == 9.5 and r["q05_median"] == 0.01
    assert r["infeasible_total"] == 3 and r["worst_subtask"] == "phi4"
    assert r["train_cost_median"] == 9.0 and r["seeds"] == "0,1,2"
    nominal = dict(r, cost_mean_median=8.0)
    rows = {("deployment", "nominal"): nominal, ("deployment", "margin"): r,
            ("deployment", "deploy_nominal"): r, ("deployment", "robust"): r,
            ("deployment", "deploy_trained"): dict(r, share_rho_min_median=0.5)}
    t = target_row("s", rows, ("ratio", 1.15))
    assert t["share_met"] and not t["cost_met"]             # 9.5 > 1.15 x 8.0 = 9.2
    assert target_row("s", rows, ("seconds", 9.5))["cost_met"]
    assert t["deploy_trained_share_rho_min_median"] == 0.5     # its own row, not robust's
