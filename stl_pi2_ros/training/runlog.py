"""A run directory: ``summary.json``, ``theta.npz``, ``scenario.yaml`` and ``episodes/*.mcap``.

Shared by ``stl-pi2 train`` and the learner node, so both leave the same files::

    RUN_DIR/
      scenario.yaml        copy of the scenario file (``stl-pi2 evaluate`` reads it)
      summary.json         rewritten atomically after every iteration; "status" is
                           "running", "finished", "interrupted" or "failed"
      theta.npz            theta (T, m) of the latest history entry and its iteration, written
                           at every recorded iteration and at the end
      checkpoint.npz       everything the rest of the run depends on, after every batch
                           (``checkpoint``: ``--resume`` / ``resume:=true`` continue from it)
      episodes/iter_KKK.mcap   recorded iterations (see ``recording.should_record``); an
                           episode being written is ``iter_KKK.mcap.part`` until complete

Every file is written atomically (``checkpoint.atomic_write``: a temporary file, ``fsync``,
``os.replace``, ``fsync`` of the directory).

Episode ``k`` holds the noise-free rollout of ``theta^(k)`` and the sample cloud of the
iteration that produced it (none for ``k = 0``).

Episodes are written by one background thread, so the training (or the node graph) goes on
while an episode is compressed: everything an episode needs is copied when it is handed over,
at most ``max_pending`` wait, and ``close`` waits for all of them before the final
``summary.json``, which lists only episodes that are complete. A background thread is also
never cut by a signal (Python raises those in the main thread only).
"""

from __future__ import annotations

import json
import shutil
import warnings
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .._version import __version__
from . import checkpoint
from .memory import episode_sample_stride
from ..recording import Disc, Episode, Scene, episode_path, should_record, write_episode
from ..scenario.loader import Scenario
from ..signals import deferred_signals


def scene_of(scenario: Scenario) -> Scene:
    """Discs (goals, obstacles), formation links and labels drawn for a scenario."""
    discs: dict[tuple, list[str]] = {}
    links = []
    for i, s in enumerate(scenario.subtasks):
        for p in s.formula.psi.predicates:
            nz = [r for r, w in enumerate(p.weights) if w != 0.0]
            if p.kind == "linear":
                continue
            if len(nz) == 1:
                kind = "goal" if p.kind == "norm_le" else "obstacle"
                discs.setdefault((p.center, p.radius, kind), []).append(s.name)
            elif len(nz) == 2 and p.center == (0.0, 0.0):
                link = (min(nz), max(nz))
                if link not in links:
                    links.append(link)
    # one disc per place: the consensus obstacle serves phi5 and phi6
    shapes = tuple(Disc(center=c, radius=r, kind=k, label=", ".join(names))
                   for (c, r, k), names in discs.items())
    return Scene(robot_names=tuple(scenario.robots), discs=shapes, links=tuple(links),
                 subtask_labels=tuple(s.formula.text for s in scenario.subtasks),
                 task_label=scenario.stl, subtask_names=scenario.subtask_names)


def episode_of(scenario: Scenario, x: np.ndarray, u: np.ndarray, samples_x=None,
               metadata: dict | None = None) -> Episode:
    """One rollout ``x (T+1, n)``, ``u (T, m)`` as an ``Episode``, with its funnels.

    ``samples_x (N, T+1, n)`` is the sample cloud drawn beside it (``plotting.plot_samples``).
    """
    t = np.arange(scenario.T + 1) * scenario.dt
    return Episode(dt=scenario.dt, x=x, u=u, rho_psi=scenario.task.psi_robustness(x),
                   gamma=np.stack([st.funnel.gamma(t) for st in scenario.subtasks], axis=-1),
                   rho_max=np.array([st.funnel.rho_max for st in scenario.subtasks]),
                   samples_x=samples_x, metadata=dict(metadata or {}))


def _atomic_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=1).encode()
    checkpoint.atomic_write(path, lambda f: f.write(text))


class RunRecorder:
    """Writes a run directory while a ``Trainer`` runs; pass ``on_entry`` as the callback.

    Parameters
    ----------
    run_dir : path
    trainer : runner.Trainer
    record_every : int or None
        Record iteration 0, 1, every ``record_every``-th and the last; None uses the
        scenario's ``recording.every``; ``-1`` records nothing.
    sources : mapping, optional
        Where each explicitly given setting came from (``{"iterations": "--iterations"}``,
        ``{"samples": "parameter"}``); every other setting is the scenario's. Written to
        ``summary.json`` under ``settings`` (see ``settings``).
    extra : dict, optional
        More top-level entries of ``summary.json`` (the node graph adds ``learning`` and
        ``shards``).
    background : bool, optional
        Write episodes in a background thread (default); False writes them in ``on_entry``.
    max_pending : int, optional
        Episodes handed over but not yet written, at most; ``on_entry`` waits beyond that.
    resume : bool, optional
        Continue the run of ``run_dir`` (``checkpoint``): ``trainer``, built with the same
        scenario and settings as the run that wrote it (else ``ConfigError``), is put back at
        its last complete batch; episode files the checkpoint does not list (one cut by the
        crash, or one written after the checkpoint) are deleted, and written again as the run
        goes on.
    """

    def __init__(self, run_dir, trainer, *, record_every: int | None = None,
                 sources: dict | None = None, extra: dict | None = None,
                 background: bool = True, max_pending: int = 2, resume: bool = False):
        if max_pending < 1:
            raise ValueError(f"max_pending must be at least 1, got {max_pending}")
        self.run_dir = Path(run_dir)
        self.trainer = trainer
        self.extra = dict(extra or {})
        s = trainer.scenario
        self.scene = scene_of(s)
        self.every = s.record_every if record_every is None else record_every
        #: the episodes written so far (complete files), in order
        self.episodes: list[Path] = []
        self.sources = dict(sources or {})
        self.max_pending = int(max_pending)
        self._writer = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="episode-writer")
                        if background else None)
        self._pending: deque[Future] = deque()
        self._checkpoints: deque[Future] = deque()   # not counted in max_pending
        self.fingerprint = checkpoint.fingerprint(s, self.settings(), trainer.learning)
        if resume:
            self._resume()
        else:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if s.source and Path(s.source).is_file():
                shutil.copyfile(s.source, self.run_dir / "scenario.yaml")
            self._save_checkpoint(*trainer.state())
        self._write_summary("running")

    def _resume(self) -> None:
        scalars, arrays, names = checkpoint.load(self.run_dir, self.fingerprint)
        self.trainer.restore(scalars, arrays)
        episodes = self.run_dir / "episodes"
        keep = set(names)
        if episodes.is_dir():
            for f in sorted(episodes.iterdir()):
                if f.name.endswith((".mcap", ".mcap.part")) and f.name not in keep:
                    f.unlink()                    # cut by the crash, or after the checkpoint
        self.episodes = [episodes / name for name in names]
        self._write_theta()

    def wants(self, iteration: int) -> bool:
        if self.every < 0:
            return False
        K = self.trainer.K
        return iteration == 1 or should_record(iteration, K, self.every)

    def on_entry(self, trainer, batch, x, u, entry) -> None:
        """Callback of ``train``: record the entry's episode if wanted; rewrite the summary.

        Raises the error of an episode that failed to be written in the background.
        """
        k = entry["iteration"]
        self._collect()
        if self.wants(k):
            # the mean policy's rollout (its first row: train_under deployment has several)
            row = min(batch.n_samples, x.shape[0] - 1) if batch is not None else x.shape[0] - 1
            self.write_episode(entry, x[row], u[row], trainer.entry_samples)
            self._write_theta()
        self.checkpoint()
        self._write_summary("running")

    def checkpoint(self) -> None:
        """Save the trainer's state now (``checkpoint.save``), once the episodes handed over
        before are complete: in the episode thread, after them (the state is copied here).
        The samples of the latest batch are kept only if the next entry's episode needs them.
        """
        tr = self.trainer
        state = tr.state(keep_samples=not tr.done and self.wants(tr.next_index - 1))
        if self._writer is None:
            self._save_checkpoint(*state)
        else:
            self._checkpoints.append(self._writer.submit(self._save_checkpoint, *state))

    def _save_checkpoint(self, scalars: dict, arrays: dict) -> None:
        checkpoint.save(self.run_dir, self.fingerprint, scalars, arrays,
                        [p.name for p in self.episodes])

    def write_episode(self, entry: dict, x: np.ndarray, u: np.ndarray, samples) -> Future:
        """Hand one episode over to the writer; the returned future gives its path.

        ``x (T+1, n)``, ``u (T, m)`` and ``samples[0] (N, T+1, n)`` are copied (the one-process
        runner reuses its buffers); the funnels and the robustness, compiled work, are computed
        here in the calling thread.
        """
        if self._writer is not None:
            while len(self._pending) >= self.max_pending:   # back-pressure, before any copy
                self._pending.popleft().result()             # the oldest; a failure raises once
        # the funnels the entry's rollout ran with: with funnel_adapt, tell has already
        # swapped the next batch's into trainer.scenario
        s = self.trainer.entry_scenario
        meta = {"scenario": s.name, "stl": s.stl, "seed": self.trainer.seed,
                "iteration": entry["iteration"], "cost": entry["cost"],
                "robustness": entry["robustness"], "lam": entry["lam"],
                "base_law": self.trainer.law.kind, "rho_min": s.rho_min,
                "package_version": __version__, "cost_name": s.cost_name,
                "subtask_robustness": list(entry["subtask_robustness"])}
        ep = episode_of(s, np.array(x), np.array(u),
                        None if samples is None else np.array(samples[0]), meta)
        stride = episode_sample_stride(s.T)
        path = episode_path(self.run_dir, entry["iteration"])
        if self._writer is None:
            future: Future = Future()
            future.set_result(self._write(path, ep, stride))
            return future
        future = self._writer.submit(self._write, path, ep, stride)
        self._pending.append(future)
        return future

    def _write(self, path: Path, ep: Episode, stride: int) -> Path:
        # under its final name only when whole: a file cut by a crash stays a .part
        part = path.with_name(path.name + ".part")
        write_episode(part, self.scene, ep, sample_stride=stride)
        out = checkpoint.finish_file(part, path)
        self.episodes.append(out)               # only whole files are listed
        return out

    def _collect(self) -> None:
        """Forget the written episodes; raise the first error of a failed one (once: it is
        forgotten too).
        """
        for queue in (self._pending, self._checkpoints):
            while queue and queue[0].done():
                queue.popleft().result()

    def wait(self) -> None:
        """Wait until every episode and checkpoint handed over is written (raises the first
        error).
        """
        for queue in (self._pending, self._checkpoints):
            while queue:
                queue.popleft().result()

    def _write_theta(self) -> None:
        """``theta`` of the latest history entry (what ``summary.json`` and the episodes show),
        and the PI^2 state after it: ``theta_next`` (the newest mean, not yet rolled out) and
        ``cov`` after ``updates`` updates (with ``learning: robots``, what the robots last
        reported).
        """
        tr = self.trainer
        arrays = dict(theta=tr.entry_theta,
                      iteration=tr.history[-1]["iteration"] if tr.history else 0,
                      theta_next=tr.pi2.theta, cov=tr.pi2.cov,
                      updates=getattr(tr.pi2, "theta_updates", tr.pi2.k))
        checkpoint.atomic_write(self.run_dir / "theta.npz", lambda f: np.savez(f, **arrays))

    def settings(self) -> dict:
        """Every method setting of the run with its origin: ``{"elite": {"value": 80.0,
        "from": "scenario"}, "iterations": {"value": 3, "from": "--iterations"}, ...}``.

        ``from`` is ``"scenario"`` (the scenario file's value, or its documented default), the
        flag or ``"parameter"`` that overrode it, or ``"default"`` for the seed.
        """
        tr = self.trainer
        values = dict(vars(tr.config))
        values.update(base_law=tr.law.kind, seed=tr.seed, record_every=self.every)
        origin = {k: self.sources.get(k, "default" if k == "seed" else "scenario")
                  for k in values}
        return {k: {"value": v, "from": origin[k]} for k, v in values.items()}

    def summary(self, status: str) -> dict:
        tr = self.trainer
        s = tr.scenario
        last = tr.history[-1] if tr.history else None
        final = None if last is None else {
            "iteration": last["iteration"], "cost": last["cost"],
            "robustness": last["robustness"], "subtask_robustness": last["subtask_robustness"]}
        return {"status": status, **self.extra, "scenario": s.name, "scenario_file": s.source,
                "stl": s.stl,
                "subtasks": [st.formula.text for st in s.subtasks],
                "subtask_names": list(s.subtask_names),
                "base_law": tr.law.kind, "seed": tr.seed, "rho_min": s.rho_min,
                "cost_name": s.cost_name, "package_version": __version__,
                "deployment": None if s.deployment is None else s.deployment.as_dict(),
                "pi2": dict(vars(tr.config)), "settings": self.settings(), "final": final,
                "history": tr.history,
                "episodes": [p.name for p in self.episodes]}

    def _write_summary(self, status: str) -> None:
        _atomic_json(self.run_dir / "summary.json", self.summary(status))

    def close(self, status: str = "finished") -> None:
        """Wait for the episodes, then write the final ``theta.npz`` and ``summary.json``.

        A SIGINT or SIGTERM meanwhile is held back until the run directory is complete (with
        the handlers of ``signals.install_sigterm_handler``; without them a Ctrl-C still
        leaves the summary written, then propagates). An episode that failed while the run
        had ``finished`` turns the status into ``failed`` and is raised after the summary; a
        run already closing as ``failed`` or ``interrupted`` only warns of it (its cause has
        been reported).
        """
        error, given = None, status
        with deferred_signals():
            try:
                try:
                    self.wait()
                except Exception as e:  # noqa: BLE001 - reported below, after the summary
                    error = e
                    self._pending.clear()
                    self._checkpoints.clear()
                if self._writer is not None:
                    self._writer.shutdown(wait=True)
            finally:
                if error is not None and status == "finished":
                    status = "failed"
                self._write_theta()
                self._write_summary(status)
        if error is not None:
            if given == "finished":
                raise error
            warnings.warn(f"an episode was not written: {type(error).__name__}: {error}",
                          RuntimeWarning, stacklevel=2)
