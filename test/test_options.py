"""The option Enums (core/options.py) and the learner's states.

A typo is an error, and every value that reaches JSON, YAML, a message or the scenario
fingerprint is the string it was.
"""

import json
from dataclasses import fields

import pytest

from stl_pi2_ros.cli import main
from stl_pi2_ros.core.options import (PI2_OPTIONS, CovStructure, FunnelAdapt, LamSchedule,
                                      Learning, Option)
from stl_pi2_ros.core.pi2 import PI2Config
from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.graph.learner_machine import STATUSES, Phase, Status
from stl_pi2_ros.graph.protocol import scenario_fingerprint

#: The values as the scenario files, summary.json and the docs spell them (unchanged).
VALUES = {
    "lam_schedule": ["log", "linear", "dual"],
    "cov_center": ["new", "old"],
    "sample_cov": ["current", "initial"],
    "cov_structure": ["full", "per_robot"],
    "weighting": ["trajectory", "per_step", "per_robot"],
    "temperature": ["fixed", "ess"],
    "funnel_adapt": ["off", "shift"],
    "train_under": ["nominal", "deployment"],
}


def test_every_string_option_of_pi2config_is_an_enum_with_its_old_values():
    strings = {f.name for f in fields(PI2Config) if isinstance(getattr(PI2Config(), f.name), str)}
    assert strings == set(PI2_OPTIONS) == set(VALUES)
    for key, option in PI2_OPTIONS.items():
        assert option.choices() == VALUES[key]
        assert all(isinstance(m, str) and m == m.value for m in option)
    assert Learning.choices() == ["central", "robots"]
    assert list(STATUSES) == ["waiting", "running", "retrying", "deploying", "finished",
                              "failed", "interrupted"]
    assert Phase.choices() == ["idle", "gathering", "calling", "running", "resetting", "pause"]


def test_strings_become_members_and_typos_are_errors():
    c = PI2Config(cov_structure="per_robot", lam_schedule="dual", funnel_adapt="shift")
    assert c.cov_structure is CovStructure.PER_ROBOT and c.lam_schedule is LamSchedule.DUAL
    assert c.funnel_adapt is FunnelAdapt.SHIFT
    assert c == PI2Config(cov_structure=CovStructure.PER_ROBOT, lam_schedule=LamSchedule.DUAL,
                          funnel_adapt=FunnelAdapt.SHIFT)
    assert c.with_overrides(cov_structure="full").cov_structure is CovStructure.FULL
    with pytest.raises(ConfigError, match=r"^pi2.cov_structure = 'per_robt': expected 'full' "
                                          r"or 'per_robot'$"):
        PI2Config(cov_structure="per_robt")
    with pytest.raises(ConfigError, match=r"^pi2.lam_schedule = 'Log': expected 'log', "
                                          r"'linear' or 'dual'$"):
        PI2Config(lam_schedule="Log")
    # what YAML 1.1 makes of 'funnel_adapt: off', and a member of another option
    with pytest.raises(ConfigError, match=r"^pi2.funnel_adapt = False: expected 'off' or"):
        PI2Config(funnel_adapt=False)
    with pytest.raises(ConfigError, match=r"pi2.cov_structure = 'robots'"):
        PI2Config(cov_structure=Learning.ROBOTS)
    with pytest.raises(ConfigError, match=r"^learning = 'swarm': expected 'central' or "
                                          r"'robots'$"):
        Learning.parse("swarm", "learning")


def test_members_print_json_and_fingerprint_as_their_strings(consensus):
    m = CovStructure.PER_ROBOT
    assert (str(m), f"{m}", f"{m:>10}", repr(m)) == ("per_robot", "per_robot", " per_robot",
                                                     "'per_robot'")
    c = consensus.pi2
    plain = {k: (v.value if isinstance(v, Option) else v) for k, v in vars(c).items()}
    assert not any(isinstance(v, Option) for v in plain.values())
    assert json.dumps(vars(c)) == json.dumps(plain)
    # the fingerprint hashes repr(sorted(settings)): the same with members as with strings
    assert repr(sorted(vars(c).items())) == repr(sorted(plain.items()))
    assert scenario_fingerprint(consensus) == 3141241003     # as main computes it with strings


def test_status_and_phase_are_different_things():
    assert Status.RUNNING == "running" == Phase.RUNNING     # strings on the wire ...
    assert Status.RUNNING is not Phase.RUNNING               # ... but not the same state
    assert Status("finished") is Status.FINISHED
    with pytest.raises(ValueError):
        Status("runing")


def test_summary_json_keeps_the_strings(config_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", str(config_dir / "consensus.yaml"), "--iterations", "1", "--samples",
                 "2", "--record-every", "-1", "--quiet", "--out", str(out),
                 "--set", "lam_schedule=linear", "--set", "funnel_adapt=off"]) == 0
    text = (out / "summary.json").read_text()
    summary = json.loads(text)
    assert summary["status"] == "finished"
    assert {k: summary["pi2"][k] for k in VALUES} == {
        "lam_schedule": "linear", "cov_center": "new", "sample_cov": "current",
        "cov_structure": "full", "weighting": "trajectory", "temperature": "fixed",
        "funnel_adapt": "off", "train_under": "nominal"}
    assert summary["settings"]["lam_schedule"] == {"value": "linear", "from": "--set"}
    assert '"cov_structure": "full"' in text
