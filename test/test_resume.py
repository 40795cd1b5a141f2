"""Resuming a run (``checkpoint``, ``RunRecorder(resume=True)``, ``stl-pi2 train --resume``):
the resumed run ends with the same bits as one that was never interrupted.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from stl_pi2_ros.errors import ConfigError
from stl_pi2_ros.recording import read_episode
from stl_pi2_ros.training import checkpoint
from stl_pi2_ros.training.runlog import RunRecorder
from stl_pi2_ros.training.runner import Trainer, run

ROOT = Path(__file__).resolve().parents[1]


def history_bits(history):
    """The history without its wall times (the only entries a resumed run may change)."""
    return [{k: v for k, v in h.items() if k != "wall_s"} for h in history]


def run_to(trainer, stop):
    """Run ``trainer`` with the one-process rollout up to (excluding) batch ``stop``."""
    s = trainer.scenario
    from stl_pi2_ros.training.runner import batch_noise

    while not trainer.done and trainer.next_index < stop:
        b = trainer.ask()
        s = trainer.scenario
        x, u = s.model.rollout(b.theta, batch_noise(s, trainer.seed, b), trainer.law.code,
                               trainer.law.gain, cumulative=True)
        trainer.tell(b, x, u)


SETTINGS = {
    "central, Nesterov": dict(iterations=5, samples=6),
    "per robot": dict(iterations=4, samples=6, cov_structure="per_robot"),
    "dual lam, ESS temperature, restarts": dict(
        iterations=5, samples=6, lam_schedule="dual", temperature="ess", nesterov_restart=True),
    "funnel adaptation": dict(iterations=5, samples=6, funnel_adapt="shift"),
}


@pytest.mark.parametrize("name", list(SETTINGS))
@pytest.mark.parametrize("stop", [2, 4])
def test_a_restored_trainer_goes_on_with_the_same_bits(consensus, name, stop, tmp_path):
    over = SETTINGS[name]
    whole = Trainer(consensus, seed=3, **over)
    run_to(whole, 10 ** 6)
    cut = Trainer(consensus, seed=3, **over)
    run_to(cut, stop)
    # through the file, as a resumed process reads it
    mark = checkpoint.fingerprint(consensus, {}, "central")
    checkpoint.save(tmp_path, mark, *cut.state(keep_samples=True), episodes=[])
    scalars, arrays, _ = checkpoint.load(tmp_path, mark)
    again = Trainer(consensus, seed=3, **over)
    again.restore(scalars, arrays)
    assert again.next_index == stop
    run_to(again, 10 ** 6)
    assert np.array_equal(again.pi2.theta, whole.pi2.theta)
    assert np.array_equal(again.pi2.cov, whole.pi2.cov)
    assert history_bits(again.history) == history_bits(whole.history)
    assert np.array_equal(again.trajectory[0], whole.trajectory[0])


def test_the_generator_state_is_what_a_prefetch_has_not_yet_taken(consensus):
    """With ``prefetch`` the next normals are drawn from copies: the saved state is the one the
    next ``ask`` starts from, and a restored trainer draws the same samples.
    """
    a = Trainer(consensus, seed=1, iterations=3, samples=4)
    a.pi2.prefetch(True)
    run_to(a, 2)
    scalars, arrays = a.state()
    b = Trainer(consensus, seed=1, iterations=3, samples=4)
    b.restore(scalars, arrays)
    assert np.array_equal(a.ask().theta, b.ask().theta)
    a.pi2.prefetch(False)


def test_a_robots_trainer_state_round_trips(consensus):
    """``learning: robots``: the learner's part (``GatheredPI2``, the latest ``Update``)."""
    a = Trainer(consensus, seed=0, learning="robots", iterations=3, samples=4)
    b = a.ask()
    x = np.zeros((b.size, consensus.T + 1, consensus.n))
    x[:] = consensus.model.x0
    u = np.zeros((b.size, consensus.T, consensus.m))
    a.tell(b, x, u)
    a.pi2.gather(1, 1, np.full((consensus.T, 2), 0.5), np.full((consensus.T, 2, 2), 0.25))
    scalars, arrays = a.state()
    c = Trainer(consensus, seed=0, learning="robots", iterations=3, samples=4)
    c.restore(json.loads(json.dumps(scalars)), arrays)
    assert c.next_index == 2 and c.pi2.k == 1 and c.pi2.reported == a.pi2.reported
    assert np.array_equal(c.update.w, a.update.w) and c.update.restart == a.update.restart
    assert np.array_equal(c.pi2.theta, a.pi2.theta) and np.array_equal(c.pi2.cov, a.pi2.cov)


def recorded(consensus, run_dir, *, stop=None, resume=False, every=1):
    """A run of K=4, N=6 recorded into ``run_dir``; ``stop``: abandoned (as by a SIGKILL)
    before batch ``stop``, without closing the recorder.
    """
    tr = Trainer(consensus, seed=0, iterations=4, samples=6)
    rec = RunRecorder(run_dir, tr, record_every=every, resume=resume, background=True)
    if stop is None:
        run(tr, rec.on_entry)
        rec.close()
        return tr, rec

    def cb(trainer, batch, x, u, entry):
        rec.on_entry(trainer, batch, x, u, entry)
        if trainer.next_index >= stop:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(tr, cb)
    rec.wait()                      # what a SIGKILL after the last checkpoint leaves
    return tr, rec


def test_the_recorder_resumes_and_writes_the_same_files(consensus, tmp_path):
    ref, _ = recorded(consensus, tmp_path / "ref")
    recorded(consensus, tmp_path / "cut", stop=3)
    ep = tmp_path / "cut" / "episodes"
    # what a crash may leave: an episode cut in the middle, one written after the checkpoint
    (ep / "iter_003.mcap.part").write_bytes(b"\x89MCAP0\r\n half an episode")
    (ep / "iter_004.mcap").write_bytes(b"stale")
    tr, rec = recorded(consensus, tmp_path / "cut", resume=True)
    assert not list(ep.glob("*.part"))
    assert history_bits(tr.history) == history_bits(ref.history)
    for name in sorted(p.name for p in (tmp_path / "ref" / "episodes").iterdir()):
        assert (ep / name).read_bytes() == (tmp_path / "ref" / "episodes" / name).read_bytes()
    a, b = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("ref", "cut"))
    assert a["episodes"] == b["episodes"] and b["status"] == "finished"
    assert history_bits(a["history"]) == history_bits(b["history"])
    za, zb = (np.load(tmp_path / d / "theta.npz") for d in ("ref", "cut"))
    assert all(np.array_equal(za[k], zb[k]) for k in za.files)


def test_another_run_is_refused_naming_what_differs(consensus, tmp_path):
    recorded(consensus, tmp_path, stop=2)
    tr = Trainer(consensus, seed=0, iterations=5, samples=6)
    with pytest.raises(ConfigError, match="setting iterations = 4 there, 5 here"):
        RunRecorder(tmp_path, tr, record_every=1, resume=True)
    tr = Trainer(consensus, seed=1, iterations=4, samples=6)
    with pytest.raises(ConfigError, match="setting seed = 0 there, 1 here"):
        RunRecorder(tmp_path, tr, record_every=1, resume=True)
    tr = Trainer(consensus, seed=0, iterations=4, samples=6)
    with pytest.raises(ConfigError, match="setting record_every = 1 there, 2 here"):
        RunRecorder(tmp_path, tr, record_every=2, resume=True)
    with pytest.raises(ConfigError, match="no checkpoint.npz"):
        RunRecorder(tmp_path / "nothing", tr, record_every=1, resume=True)


def test_another_scenario_file_or_version_is_refused(consensus, navigation, tmp_path,
                                                     monkeypatch):
    recorded(consensus, tmp_path, stop=2)
    tr = Trainer(navigation, seed=0, iterations=4, samples=6)
    with pytest.raises(ConfigError, match="scenario 'consensus' there, 'navigation' here"):
        RunRecorder(tmp_path, tr, record_every=1, resume=True)
    edited = tmp_path / "edited.yaml"
    edited.write_text(Path(consensus.source).read_text() + "\n# edited\n")
    from stl_pi2_ros import load_scenario
    tr = Trainer(load_scenario(edited), seed=0, iterations=4, samples=6)
    with pytest.raises(ConfigError, match="scenario file's contents differ"):
        RunRecorder(tmp_path, tr, record_every=1, resume=True)
    monkeypatch.setattr(checkpoint, "__version__", "0.0.0-other")
    tr = Trainer(consensus, seed=0, iterations=4, samples=6)
    with pytest.raises(ConfigError, match="package version .* there, 0.0.0-other here"):
        RunRecorder(tmp_path, tr, record_every=1, resume=True)


def test_cli_refuses_on_one_line(consensus, tmp_path, capsys):
    from stl_pi2_ros.cli import main

    recorded(consensus, tmp_path, stop=2)
    assert main(["train", str(consensus.source), "--iterations", "4", "--samples", "7",
                 "--record-every", "1", "--quiet", "--resume", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "setting samples = 6 there, 7 here" in err


# ----- SIGKILL at a random moment, in a subprocess ---------------------------------------------
TRAIN = [sys.executable, "-m", "stl_pi2_ros.cli", "train", "config/consensus.yaml",
         "--iterations", "6", "--samples", "10", "--record-every", "1", "--quiet"]


def train(out, *extra, timeout=120):
    return subprocess.run(TRAIN + ["--out", str(out), *extra], cwd=ROOT, timeout=timeout,
                          capture_output=True, text=True)


def final_bits(run_dir):
    z = np.load(run_dir / "theta.npz")
    s = json.loads((run_dir / "summary.json").read_text())
    return ({k: z[k].tobytes() for k in z.files}, history_bits(s["history"]), s["episodes"],
            s["status"])


def start(out, *extra):
    """Start a training in a subprocess; return it once its run directory is written."""
    p = subprocess.Popen(TRAIN + ["--out", str(out), *extra], cwd=ROOT,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (Path(out) / "checkpoint.npz").exists() and p.poll() is None:
        if time.monotonic() > deadline:
            p.kill()
            raise TimeoutError(f"{out}: no checkpoint after 120 s")
        time.sleep(0.005)
    return p


def kill_and_resume(tmp_path, kills: int, seed: int):
    """``kills`` runs, each SIGKILLed at a random moment and resumed until finished; every
    one must end with the bits of an uninterrupted run, with every MCAP file readable.
    """
    ref = tmp_path / "ref"
    p = start(ref)
    t0 = time.monotonic()
    assert p.wait(120) == 0
    span = time.monotonic() - t0       # from the first checkpoint to the end of a run
    rng = random.Random(seed)
    want = final_bits(ref)
    landed = []
    for i in range(kills):
        d = tmp_path / f"kill{i}"
        p = start(d)
        time.sleep(rng.uniform(0.0, span))
        p.send_signal(signal.SIGKILL)
        p.wait(30)
        with np.load(d / "checkpoint.npz") as z:     # where the kill landed
            landed.append(json.loads(str(z["meta"]))["state"]["next_index"])
        for f in (d / "episodes").glob("*.mcap"):
            read_episode(f)                # every whole episode is readable even now
        res = train(d, "--resume", str(d))
        assert res.returncode == 0, res.stderr
        assert final_bits(d) == want, f"kill {i} (random seed {seed}) before batch {landed[-1]}"
        for f in sorted((d / "episodes").iterdir()):
            assert f.suffix == ".mcap", f
            read_episode(f)
            assert f.read_bytes() == (ref / "episodes" / f.name).read_bytes(), f
    print(f"span {span:.2f} s; the kills landed before batches {landed}")
    return landed


def test_sigkill_at_random_moments_three_times(tmp_path):
    kill_and_resume(tmp_path, 3, seed=int.from_bytes(os.urandom(4), "little"))


@pytest.mark.slow
def test_sigkill_at_random_moments_twenty_times(tmp_path):
    kill_and_resume(tmp_path, 20, seed=int.from_bytes(os.urandom(4), "little"))
