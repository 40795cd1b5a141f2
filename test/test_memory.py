"""The memory estimate of a run, and the refusal of a run that does not fit."""

import tracemalloc

import pytest

from stl_pi2_ros import ConfigError, Trainer, load_scenario, train
from stl_pi2_ros.training.memory import F64, check, estimate


def test_estimate_terms_by_hand():
    # T = 10 steps, n = m = 2, M = 3 subtasks, N = 4 samples: B = 5 rollouts
    e = estimate(10, 2, 3, 4, noise=True)
    assert e.terms == {"theta and k_t": F64 * 4 * 5 * 10 * 2,
                       "x and u": F64 * 3 * (5 * 11 * 2 + 5 * 10 * 2),
                       "sampling": F64 * 4 * 10 * 2,
                       "episodes": F64 * 2 * (4 * 11 * 2 + 11 * (2 + 2 * 3) + 10 * 2),
                       "episode writer": 4 * 2 ** 20 + 128 * 4 * 1 * 11,
                       "noise": F64 * 2 * 5 * 10 * 2,
                       "robustness": F64 * 5 * 11 * (3 + 4),
                       "covariances": F64 * 2 * 10 * 2 * 2,
                       "funnels": F64 * 11 * 3}
    assert e.total == sum(e.terms.values())
    assert estimate(10, 2, 3, 4, noise=False).terms["noise"] == 0


def test_estimate_bounds_the_measured_peak(navigation_noisy):
    s = navigation_noisy
    train(s, iterations=1, samples=20)                      # compile first
    tracemalloc.start()
    train(s, iterations=2, samples=20)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert estimate(s.T, s.n, len(s.subtasks), 20, noise=True).total >= peak


def test_estimate_bounds_the_peak_of_a_recorded_run(consensus, tmp_path):
    """Recording every iteration, as stl-pi2 train does: the episodes wait in memory."""
    from stl_pi2_ros.training.runlog import RunRecorder
    from stl_pi2_ros.training.runner import run

    train(consensus, iterations=1, samples=2)                 # compile first
    tracemalloc.start()
    tr = Trainer(consensus, iterations=3, samples=30)
    recorder = RunRecorder(tmp_path / "run", tr, record_every=1)
    run(tr, recorder.on_entry)
    recorder.close()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert estimate(consensus.T, consensus.n, len(
        consensus.subtasks), 30, noise=False).total >= peak


def test_check_names_estimate_sizes_and_available():
    e = estimate(10_000_000, 6, 7, 100, noise=False)
    with pytest.raises(ConfigError) as info:
        check(e, available=4 * 2 ** 30)
    msg = str(info.value)
    assert "N = 100 samples x T = 10000000 steps x m = 6 inputs need about 678.2 GiB" in msg
    assert "but 4.0 GiB are available" in msg and "theta and k_t 180.6 GiB" in msg
    check(estimate(100, 6, 7, 100, noise=False), available=4 * 2 ** 30)     # fits: no error


def test_trainer_refuses_a_horizon_that_does_not_fit(config_dir, tmp_path, monkeypatch):
    from stl_pi2_ros.training import memory
    monkeypatch.setattr(memory, "available_bytes", lambda: 8 * 2 ** 30)
    text = (config_dir / "consensus.yaml").read_text().replace("horizon: 10.0",
                                                               "horizon: 100000.0")
    f = tmp_path / "long.yaml"
    f.write_text(text)
    s = load_scenario(f)                      # loading allocates nothing of size T
    assert s.T == 10_000_000
    with pytest.raises(ConfigError, match=r"T = 10000000 steps .* are available"):
        Trainer(s)
