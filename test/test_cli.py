"""The stl-pi2 command line: train, evaluate, inspect, plot, check; interruption."""

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from stl_pi2_ros import load_scenario, train
from stl_pi2_ros.cli import main
from stl_pi2_ros.recording import read_episode


def test_train_writes_summary_theta_and_episodes(config_dir, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["train", str(config_dir / "consensus.yaml"), "--iterations", "3", "--samples", "8",
               "--seed", "2", "--out", str(out), "--record-every", "2", "--quiet"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "finished"
    assert {"scenario", "base_law", "seed", "final", "history", "stl"} <= set(summary)
    assert summary["scenario"] == "consensus" and summary["base_law"] == "ppc"
    assert summary["seed"] == 2
    assert {"cost", "robustness", "subtask_robustness"} <= set(summary["final"])
    assert [h["iteration"] for h in summary["history"]] == [0, 1, 2, 3]
    for h in summary["history"]:
        assert {"iteration", "cost", "robustness", "lam", "wall_s"} <= set(h)
    assert printed["cost"] == summary["final"]["cost"]
    # the same numbers as the library call
    ref = train(load_scenario(config_dir / "consensus.yaml"), seed=2, iterations=3, samples=8)
    np.testing.assert_array_equal(np.load(out / "theta.npz")["theta"], ref.theta)
    assert summary["final"]["cost"] == ref.final["cost"]
    # episodes 0, 1, 2 and the last (3) by the policy 0, 1, every 2nd, last
    names = sorted(p.name for p in (out / "episodes").glob("*.mcap"))
    assert names == ["iter_000.mcap", "iter_001.mcap", "iter_002.mcap", "iter_003.mcap"]
    scene, ep = read_episode(out / "episodes" / "iter_003.mcap")
    np.testing.assert_array_equal(ep.x, ref.trajectory[0])
    assert ep.metadata["iteration"] == 3 and ep.metadata["seed"] == 2
    assert (out / "scenario.yaml").is_file()

    # evaluate: R noise-free runs of a deterministic scenario have zero spread
    assert main(["evaluate", str(out), "--runs", "3"]) == 0
    text = capsys.readouterr().out
    assert "3 runs without noise" in text
    ev = json.loads((out / "evaluation.json").read_text())
    assert ev["cost_std"] == 0.0 and ev["cost_mean"] == pytest.approx(ref.final["cost"])

    assert main(["inspect", str(out / "episodes" / "iter_001.mcap")]) == 0
    text = capsys.readouterr().out
    assert "/robot1/pose" in text and "geometry_msgs/msg/PoseStamped" in text

    assert main(["plot", str(out)]) == 0
    pngs = capsys.readouterr().out.split()
    assert len(pngs) >= 4 and all(os.path.getsize(p) > 5000 for p in pngs)


def test_check_and_errors(config_dir, tmp_path, capsys):
    assert main(["check", str(config_dir / "consensus.yaml")]) == 0
    out = capsys.readouterr().out
    assert "rho = -2.3760, C = 4.9512" in out and "F[0,3] G[0,inf]" in out
    bad = tmp_path / "bad.yaml"
    bad.write_text((config_dir / "navigation.yaml").read_text().replace("dt: 0.05", "dt: -1"))
    assert main(["train", str(bad), "--quiet"]) == 2
    assert "dt = -1: expected a number > 0" in capsys.readouterr().err
    assert main(["train", str(tmp_path / "missing.yaml"), "--quiet"]) == 2
    assert main(["evaluate", str(tmp_path)]) == 2
    assert "no summary.json" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "--base-law", "pid"])


# The real CLI in a child process that tells the parent, on stdout, when each history entry has
# been recorded: the parent signals on that event instead of polling the run directory.
TRAIN_CHILD = r"""
import sys
from stl_pi2_ros import cli
from stl_pi2_ros.training import runlog

on_entry = runlog.RunRecorder.on_entry

def announce(self, trainer, batch, x, u, entry):
    on_entry(self, trainer, batch, x, u, entry)
    print("RECORDED", entry["iteration"], flush=True)

runlog.RunRecorder.on_entry = announce
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_training_keeps_what_was_recorded(config_dir, tmp_path, sig):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", TRAIN_CHILD, "train", str(config_dir / "consensus.yaml"),
         "--iterations", "400", "--samples", "20", "--record-every", "1", "--out", str(out),
         "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:                # iterations 0, 1 and 2 are recorded
            if line.split() == ["RECORDED", "2"]:
                break
        else:
            pytest.fail(f"the child ended early: {proc.stderr.read()}")
        proc.send_signal(sig)
        proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == (130 if sig == signal.SIGINT else 143)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert len(summary["history"]) >= 3
    assert np.load(out / "theta.npz")["theta"].shape == (1000, 6)
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    for f in sorted((out / "episodes").glob("*.mcap")):
        read_episode(f)                                     # mcap reader
        with AnyReader([f], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
            assert sum(1 for _ in r.messages()) > 0


def test_theta_file_matches_the_summary_after_an_interrupt(config_dir, tmp_path):
    from stl_pi2_ros import Trainer
    from stl_pi2_ros.training.runlog import RunRecorder
    from stl_pi2_ros.training.runner import run

    s = load_scenario(config_dir / "consensus.yaml")
    tr = Trainer(s, seed=1, iterations=5, samples=6)
    rec = RunRecorder(tmp_path / "run", tr, record_every=-1)

    def stop_after_three(trainer, batch, x, u, entry):
        rec.on_entry(trainer, batch, x, u, entry)
        if len(trainer.history) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(tr, stop_after_three)
    rec.close("interrupted")
    saved = np.load(tmp_path / "run" / "theta.npz")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert int(saved["iteration"]) == summary["final"]["iteration"] == 2
    x, u = s.rollout(saved["theta"])
    assert float(s.cost(x, u)[0]) == summary["final"]["cost"]
    assert not np.array_equal(saved["theta_next"], saved["theta"])


# ----- bad input: one line "stl-pi2: error: ...", exit 2, nothing written (issue 9) ---------
def _scenario_with(config_dir, tmp_path, old, new, name="consensus.yaml"):
    text = (config_dir / name).read_text()
    assert old in text
    f = tmp_path / f"edited{len(list(tmp_path.glob('edited*.yaml')))}.yaml"
    f.write_text(text.replace(old, new))
    return f


def _bad_inputs(config_dir, tmp_path):
    readme = config_dir.parent / "README.md"
    out = ["--out", str(tmp_path / "run"), "--quiet"]
    return {
        "directory as scenario": (["train", str(tmp_path)] + out,
                                  "is a directory; expected a scenario YAML file"),
        "not an MCAP file": (["inspect", str(readme)], "README.md: not an MCAP file"),
        "missing MCAP file": (["inspect", str(tmp_path / "x.mcap")], "no such file"),
        "not a run directory": (["plot", str(tmp_path)], "no summary.json"),
        "infinite initial state": (["train", str(_scenario_with(
            config_dir, tmp_path, "[3.0, 0.8]", "[.inf, 0.8]"))] + out,
            "initial_state[0] = [inf, 0.8]: expected [x, y] (two finite numbers)"),
        "NaN initial state": (["train", str(_scenario_with(
            config_dir, tmp_path, "[3.0, 0.8]", "[.nan, 0.8]"))] + out,
            "initial_state[0] = [nan, 0.8]: expected [x, y]"),
        "radius 0": (["train", str(_scenario_with(
            config_dir, tmp_path, "radius: 0.1}]\n    funnel: {rho_max: 0.1, gamma_0: -4.0",
            "radius: 0}]\n    funnel: {rho_max: 0.1, gamma_0: -4.0"))] + out,
            "task[0].psi[0].radius = 0: expected a number > 0"),
        "horizon too long": (["train", str(_scenario_with(
            config_dir, tmp_path, "horizon: 10.0", "horizon: 100000.0"))] + out,
            "T = 10000000 steps x m = 6 inputs need about 678.2 GiB"),
        "elite=abc": (["train", str(config_dir / "consensus.yaml"), "--set", "elite=abc"] + out,
                      "pi2.elite = 'abc': expected a percentage in (0, 100]"),
        "unknown --set key": (["train", str(config_dir / "consensus.yaml"), "--set",
                               "elit=50"] + out, "unknown PI2 setting(s) ['elit']"),
        "--set without value": (["train", str(config_dir / "consensus.yaml"), "--set",
                                 "elite="] + out, "expected a value after '='"),
        "--iterations and --set disagree": (["train", str(config_dir / "consensus.yaml"),
                                             "--iterations", "2", "--set", "iterations=3"] + out,
                                            "--iterations 2 and --set iterations=3 disagree"),
    }


CASES = ["directory as scenario", "not an MCAP file", "missing MCAP file", "not a run directory",
         "infinite initial state", "NaN initial state", "radius 0", "horizon too long",
         "elite=abc", "unknown --set key", "--set without value",
         "--iterations and --set disagree"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_ends_in_one_error_line(config_dir, tmp_path, capsys, monkeypatch, case):
    from stl_pi2_ros.training import memory
    monkeypatch.setattr(memory, "available_bytes", lambda: 8 * 2 ** 30)
    argv, expected = _bad_inputs(config_dir, tmp_path)[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(argv) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("stl-pi2: error: "), captured.err
    assert expected in lines[0]
    assert captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == before     # nothing written


def test_set_iterations_is_applied_and_recorded(config_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", str(config_dir / "navigation.yaml"), "--set", "iterations=3",
                 "--set", "cov_min=2e-7", "--samples", "6", "--out", str(out),
                 "--record-every", "-1", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert [h["iteration"] for h in summary["history"]] == [0, 1, 2, 3]
    s = summary["settings"]
    assert s["iterations"] == {"value": 3, "from": "--set"}
    assert s["cov_min"] == {"value": 2e-7, "from": "--set"}
    assert s["samples"] == {"value": 6, "from": "--samples"}
    assert s["elite"] == {"value": 25.0, "from": "scenario"}
    assert s["record_every"] == {"value": -1, "from": "--record-every"}
    assert s["seed"] == {"value": 0, "from": "default"}
    assert s["base_law"] == {"value": "ppc", "from": "scenario"}
    assert summary["subtask_names"] == ["phi1", "phi2"]


def test_subtask_names_reach_output_and_topics(config_dir, tmp_path, capsys):
    f = _scenario_with(config_dir, tmp_path, "  - name: phi1\n", "  - name: goal\n",
                       "navigation.yaml")
    assert main(["check", str(f)]) == 0
    text = capsys.readouterr().out
    assert "  goal: rho = " in text and "  phi2: rho = " in text
    out = tmp_path / "run"
    assert main(["train", str(f), "--iterations", "1", "--samples", "4", "--out", str(out),
                 "--quiet"]) == 0
    capsys.readouterr()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["subtask_names"] == ["goal", "phi2"]
    assert main(["inspect", str(out / "episodes" / "iter_001.mcap")]) == 0
    text = capsys.readouterr().out
    assert "/stl/goal/funnel" in text and "/stl/phi2/funnel" in text
    scene, ep = read_episode(out / "episodes" / "iter_001.mcap")
    assert scene.subtask_names == ("goal", "phi2") and not np.isnan(ep.gamma).any()


@pytest.mark.parametrize("when", ["during", "at_close"])
def test_an_episode_that_cannot_be_written_fails_the_run(config_dir, tmp_path, capsys,
                                                         monkeypatch, when):
    """A full disk, say: one line on stderr, exit code 2, and the summary says "failed"."""
    from stl_pi2_ros.training import runlog
    real = runlog.write_episode
    calls = []

    def full_disk(path, scene, ep, **kw):
        calls.append(path)
        if when == "during" or len(calls) == 4:          # the last one: the run has finished
            raise OSError(28, "No space left on device", str(path))
        return real(path, scene, ep, **kw)

    monkeypatch.setattr(runlog, "write_episode", full_disk)
    out = tmp_path / "run"
    code = main(["train", str(config_dir / "consensus.yaml"), "--iterations", "3", "--samples",
                 "4", "--record-every", "1", "--out", str(out), "--quiet"])
    assert code == 2
    assert "No space left on device" in capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed"
    if when == "at_close":
        assert summary["episodes"] == ["iter_000.mcap", "iter_001.mcap", "iter_002.mcap"]
        assert len(summary["history"]) == 4
