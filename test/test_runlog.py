"""The run directory's episodes, written by ``RunRecorder``'s background thread."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from stl_pi2_ros.training import runlog
from stl_pi2_ros.recording import read_episode
from stl_pi2_ros.training.runlog import RunRecorder
from stl_pi2_ros.training.runner import Trainer, run


@pytest.fixture
def full_disk(monkeypatch):
    """Every episode write fails as on a full disk."""
    def broken(path, scene, ep, **kw):
        raise OSError("disk full")

    monkeypatch.setattr(runlog, "write_episode", broken)


def small(consensus):
    return Trainer(consensus, seed=0, iterations=3, samples=6)


def summary(run_dir):
    return json.loads((run_dir / "summary.json").read_text())


def test_background_and_foreground_write_the_same_files(consensus, tmp_path):
    dirs = {}
    for background in (True, False):
        tr = small(consensus)
        rec = RunRecorder(tmp_path / str(background), tr, record_every=1, background=background)
        run(tr, rec.on_entry)
        rec.close()
        dirs[background] = tmp_path / str(background)
    names = sorted(p.name for p in (dirs[True] / "episodes").glob("*.mcap"))
    assert names == ["iter_000.mcap", "iter_001.mcap", "iter_002.mcap", "iter_003.mcap"]
    assert summary(dirs[True])["episodes"] == summary(dirs[False])["episodes"] == names
    for name in names:
        a = (dirs[True] / "episodes" / name).read_bytes()
        assert a == (dirs[False] / "episodes" / name).read_bytes(), name


def test_the_arrays_handed_over_may_be_overwritten_at_once(consensus, tmp_path):
    """The one-process runner reuses its output buffers; the episode keeps what it was given."""
    tr = small(consensus)
    kept = {}
    release = threading.Event()
    real = runlog.write_episode

    def slow(path, scene, ep, **kw):
        release.wait(10)
        return real(path, scene, ep, **kw)

    rec = RunRecorder(tmp_path / "run", tr, record_every=1, max_pending=8)
    try:
        runlog.write_episode = slow

        def scribble(trainer, batch, x, u, entry):
            kept[entry["iteration"]] = (x[-1].copy(), u[-1].copy(),
                                        None if trainer.entry_samples is None
                                        else trainer.entry_samples[0].copy())
            rec.on_entry(trainer, batch, x, u, entry)
            x[...] = np.nan                      # what the next batches would do to the buffer
            u[...] = np.nan
            if trainer.entry_samples is not None:
                trainer.entry_samples[0][...] = np.nan

        run(tr, scribble)
        release.set()
        rec.close()
    finally:
        runlog.write_episode = real
    for k, (x, u, samples) in kept.items():
        _, ep = read_episode(tmp_path / "run" / "episodes" / f"iter_{k:03d}.mcap")
        np.testing.assert_array_equal(ep.x, x)
        np.testing.assert_array_equal(ep.u, u)
        if samples is not None:
            stride = max(1, consensus.T // 100)
            np.testing.assert_array_equal(ep.samples_x, samples[:, ::stride])


def test_summary_lists_only_complete_episodes(consensus, tmp_path):
    tr = small(consensus)
    release, started = threading.Event(), threading.Event()
    real = runlog.write_episode

    def blocked(path, scene, ep, **kw):
        started.set()
        release.wait(10)
        return real(path, scene, ep, **kw)

    rec = RunRecorder(tmp_path / "run", tr, record_every=-1, max_pending=1)
    try:
        runlog.write_episode = blocked
        batch = tr.ask()
        x, u = tr.scenario.model.rollout(batch.theta,
                                         np.zeros((batch.size, tr.scenario.T, tr.scenario.n)),
                                         tr.law.code, tr.law.gain)
        entry = tr.tell(batch, x, u)
        rec.write_episode(entry, x[-1], u[-1], None)
        started.wait(10)
        rec._write_summary("running")
        assert summary(tmp_path / "run")["episodes"] == []          # still being written
        release.set()
        rec.close()
    finally:
        runlog.write_episode = real
    assert summary(tmp_path / "run")["episodes"] == ["iter_000.mcap"]


def test_back_pressure_holds_at_most_max_pending(consensus, tmp_path):
    tr = small(consensus)
    most = [0]
    lock = threading.Lock()
    real = runlog.write_episode
    rec = RunRecorder(tmp_path / "run", tr, record_every=1, max_pending=1)

    def counted(path, scene, ep, **kw):
        with lock:
            most[0] = max(most[0], len(rec._pending))
        return real(path, scene, ep, **kw)

    try:
        runlog.write_episode = counted
        run(tr, rec.on_entry)
        rec.close()
    finally:
        runlog.write_episode = real
    assert most[0] == 1
    assert len(summary(tmp_path / "run")["episodes"]) == 4
    with pytest.raises(ValueError, match="max_pending"):
        RunRecorder(tmp_path / "other", tr, max_pending=0)


def test_a_failed_episode_is_raised_and_the_run_marked_failed(consensus, tmp_path, full_disk):
    tr = small(consensus)                         # raised to the training by a later on_entry
    rec = RunRecorder(tmp_path / "a", tr, record_every=1)
    with pytest.raises(OSError, match="disk full"):
        run(tr, rec.on_entry)
    assert len(tr.history) < 4
    rec.close("interrupted")
    assert summary(tmp_path / "a")["status"] == "interrupted"

    tr = small(consensus)                         # or by close, after the summary
    rec = RunRecorder(tmp_path / "b", tr, record_every=-1)
    run(tr, rec.on_entry)
    rec.write_episode(tr.history[-1], *tr.trajectory, None)
    with pytest.raises(OSError, match="disk full"):
        rec.close()
    s = summary(tmp_path / "b")
    assert s["status"] == "failed" and s["episodes"] == []
    assert (tmp_path / "b" / "theta.npz").exists()


def test_a_failure_seen_by_the_back_pressure_is_raised_once(consensus, tmp_path, full_disk):
    """The failed episode is forgotten once raised: closing the failed run only warns."""
    tr = small(consensus)
    rec = RunRecorder(tmp_path / "run", tr, record_every=1, max_pending=1)
    with pytest.raises(OSError, match="disk full"):
        run(tr, rec.on_entry)
    assert not rec._pending                       # the failed one was forgotten
    rec.close("failed")                           # so closing does not raise it again
    tr = small(consensus)                         # one still pending at close: a warning
    rec = RunRecorder(tmp_path / "run2", tr, record_every=-1)
    run(tr, rec.on_entry)
    rec.write_episode(tr.history[-1], *tr.trajectory, None)
    with pytest.warns(RuntimeWarning, match="not written"):
        rec.close("interrupted")
    assert summary(tmp_path / "run")["status"] == "failed"
    assert summary(tmp_path / "run2")["status"] == "interrupted"


def test_an_episode_shows_the_funnels_its_rollout_ran_with(consensus, tmp_path):
    """With funnel_adapt the funnels move between batches; each episode keeps its own."""
    tr = Trainer(consensus, seed=0, iterations=4, samples=6, funnel_adapt="shift")
    used = {}
    real_ask = tr.ask

    def ask():
        batch = real_ask()
        s = tr.scenario                              # what the runner rolls out with
        t = np.arange(s.T + 1) * s.dt
        used[batch.index - 1] = np.stack([st.funnel.gamma(t) for st in s.subtasks], axis=-1)
        return batch

    tr.ask = ask
    rec = RunRecorder(tmp_path / "run", tr, record_every=1)
    run(tr, rec.on_entry)
    rec.close()
    moved = 0
    for k, gamma in used.items():
        _, ep = read_episode(tmp_path / "run" / "episodes" / f"iter_{k:03d}.mcap")
        np.testing.assert_array_equal(ep.gamma, gamma)
        moved += k > 0 and not np.array_equal(gamma, used[0])
    assert moved > 0                                   # the funnels did move
