"""The learner's state machine, without rclpy: the training loop of ``runner.run`` driven by
messages, with retries, timeouts on an injected clock, shards and learning on the robots.

It runs exactly ::

    while not trainer.done:
        batch = trainer.ask()
        x, u = <the simulators and the controllers simulate batch>
        trainer.tell(batch, x, u)           # + recording, progress

where the middle line is one or more *tries* of the batch. The learner node is a thin adapter:
it turns ROS messages, service replies and a timer into the ``on_*`` calls below, and performs
what the machine asks through its ``io`` (``LearnerIO``: publish, call a service, record, log).

States (``status``)::

    waiting ──peers connected──► running ──batch done──► running (next batch) ...
       │                          │  ▲                        │
       │ startup_timeout          │  └─reset replies─ retrying │ last batch
       ▼                          ▼ a try failed              ▼
     failed ◄──── no try left ── retrying              finished ──deploy──► deploying

A try of batch ``k``: ``io.send`` publishes the spec (and the feedforward, or with
``learning: robots`` the ``RobotUpdate``) of every non-empty shard; with ``robots`` the
machine first *gathers* every controller's ``BlockReport`` (the robots' ``theta`` and ``cov``
after ``k - 1`` updates, for ``theta.npz`` and the recordings; once per batch); then it calls
every shard's ``run_batch`` (a refusal is asked again after ``RECALL_DELAY``) and assembles
the shards' trajectories (``shards.ShardAssembly``). A try fails on a simulator's step
timeout, a malformed trajectory, or no result within ``batch_timeout``; it is retried after
every shard's ``reset`` replied, up to ``max_retries`` times, then the run ``failed``. A
simulator or controller that refuses the scenario fails the run at once.

Recording an entry needs the ``theta`` after the batch's update: with ``robots`` that is known
only from the next batch's gathering, so the entry is recorded then (the last entry at once).

A controller that died and was respawned (``respawn:=true``) rejoins at the next try of the
batch. With ``robots`` it has lost its block: it says so (``on_lost_state``) and the machine
gives it back from its copies of the robot's reports (``decentral.BlockCopies``,
``io.send_restore``), so the run ends with the same bits as without the crash.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from ..core.options import Option
from .lockstep import BatchBook
from ..training.runner import Batch, Trainer, single_threaded_blas
from .shards import ShardAssembly, split_rows

#: Wait before asking a simulator again after it refused to start a batch (seconds).
RECALL_DELAY = 0.05


class Status(Option):
    """``LearnerMachine.status``: where the run is (the diagram above); ``summary.json``'s
    ``status`` and the learner's exit code come from it.
    """

    WAITING = "waiting"
    RUNNING = "running"
    RETRYING = "retrying"
    DEPLOYING = "deploying"
    FINISHED = "finished"
    FAILED = "failed"
    INTERRUPTED = "interrupted"


class Phase(Option):
    """``LearnerMachine.phase``: what the current try waits for."""

    IDLE = "idle"                # no try in flight
    GATHERING = "gathering"      # the controllers' BlockReports (learning: robots)
    CALLING = "calling"          # every shard's run_batch reply
    RUNNING = "running"          # the shards' trajectories
    RESETTING = "resetting"      # every shard's reset reply, before a retry
    PAUSE = "pause"              # between two deployment rollouts


#: The values of ``LearnerMachine.status``.
STATUSES = tuple(Status.choices())

#: The phases a try's ``batch_timeout`` runs in.
WAITING_FOR_PEERS = (Phase.GATHERING, Phase.CALLING, Phase.RUNNING, Phase.RESETTING)

#: The statuses a run ends in.
ENDED = (Status.FINISHED, Status.FAILED, Status.INTERRUPTED)


class LearnerIO(Protocol):
    """What the machine asks of its adapter (the learner node, or a test double)."""

    def peers_missing(self) -> list[str]: ...
    def send(self, job: "Try") -> None: ...
    def call_run(self, shard: int, ident: tuple) -> None: ...
    def call_reset(self, shard: int, ident: tuple) -> None: ...
    def record(self, batch: Batch, x: np.ndarray, u: np.ndarray, entry: dict) -> None: ...
    def progress(self, entry: dict, batch: Batch, tries: int, wall_s: float) -> None: ...
    def deployment(self, index: int, x: np.ndarray, u: np.ndarray) -> None: ...
    def close(self, status: str) -> None: ...
    def log(self, level: str, text: str) -> None: ...

    def send_restore(self, shard: int, robot: int, batch: int, updates: int, draws: int,
                     size: int, theta: np.ndarray, theta_hat: np.ndarray, cov: np.ndarray,
                     alpha: float) -> None: ...


@dataclass(eq=False)
class Try:
    """One try of a batch: what ``io.send`` publishes, and what comes back.

    ``bounds[k]`` are shard ``k``'s rows ``(lo, hi)``; ``shards`` the non-empty ones.
    ``updates`` (``robots``) is the count of updates the robots must have applied once they
    applied ``update`` (the weights of the previous batch, or None), ``draws`` the samples each
    robot draws.
    """

    batch: Batch
    attempt: int
    bounds: list
    shards: list
    pieces: ShardAssembly
    updates: int = 0
    draws: int = 0
    update: object = None

    @property
    def ident(self) -> tuple[int, int]:
        return (self.batch.index, self.attempt)


@dataclass
class _Gather:
    """Block reports awaited from every (shard, robot) of a batch's non-empty shards."""

    batch: int
    updates: int
    want: set
    got: dict = field(default_factory=dict)


class LearnerMachine:
    """See the module docstring.

    Parameters
    ----------
    trainer : runner.Trainer
        ``learning`` (``'central'`` or ``'robots'``) is the trainer's.
    io : LearnerIO
    run : int
        Run id.
    shards : int
        Simulators ``S`` the batches are split across.
    clock : callable
        Seconds (``time.monotonic``; a test passes its own).
    startup_timeout, batch_timeout : float
        Seconds.
    report_timeout : float
        Seconds to wait for every controller's block report (``robots``).
    max_retries : int
    deploy : bool
        After training, keep running the final mean policy (one noisy rollout at a time).
    deploy_pause : float
        Seconds between two deployment rollouts.
    """

    def __init__(self, trainer: Trainer, io: LearnerIO, *, run: int, shards: int = 1,
                 clock: Callable[[], float] = time.monotonic, startup_timeout: float = 30.0,
                 batch_timeout: float = 120.0, max_retries: int = 2, deploy: bool = False,
                 deploy_pause: float = 1.0, report_timeout: float = 5.0):
        if shards < 1:
            raise ValueError(f"shards = {shards}: expected >= 1")
        self.trainer = trainer
        self.io = io
        self.run = int(run)
        self.S = int(shards)
        self.R = trainer.scenario.R
        self.T = trainer.scenario.T
        self.clock = clock
        self.startup_timeout = float(startup_timeout)
        self.batch_timeout = float(batch_timeout)
        self.report_timeout = float(report_timeout)
        self._report_deadline = math.inf
        self.book = BatchBook(self.run, max_retries)
        self.deploy = bool(deploy)
        self.deploy_pause = float(deploy_pause)
        self.status = Status.WAITING
        self.phase = Phase.IDLE
        self.error: str | None = None
        self.job: Try | None = None
        self.deployed = 0
        self.ignored = 0             # trajectories and reports of another run, batch or try
        self._t0 = clock()
        self._t_batch = self._t0
        self._deadline = math.inf
        self._recall: dict[int, float] = {}
        self._started: set[int] = set()
        self._resets: set[int] = set()
        self._gather: _Gather | None = None
        self._gathered_batch: int | None = None
        self._deferred: tuple | None = None
        self._resume_at = 0.0
        self._refusal = ""
        self.restores = 0            # blocks given back to respawned controllers (robots)

    # ----- state ---------------------------------------------------------------------------
    @property
    def robots_mode(self) -> bool:
        return self.trainer.remote

    @property
    def done(self) -> bool:
        return self.status in ENDED

    @property
    def max_retries(self) -> int:
        return self.book.max_retries

    @max_retries.setter
    def max_retries(self, value: int) -> None:
        self.book.max_retries = int(value)

    # ----- the clock -----------------------------------------------------------------------
    def tick(self) -> None:
        """Call periodically: startup, deadlines, re-calls and deployment pauses."""
        if self.done:
            return
        now = self.clock()
        if self.status is Status.WAITING:
            missing = self.io.peers_missing()
            if not missing:
                self.status = Status.RUNNING
                self.io.log("info", "simulators and controllers connected: training")
                self._next_batch()
            elif now - self._t0 > self.startup_timeout:
                # the usual cause on a first launch: every node compiling its kernels into a
                # cold cache (after an install or an upgrade) on a loaded machine
                self.fail(f"startup timeout after {self.startup_timeout} s: "
                          + "; ".join(missing) + " (a first launch compiles the kernels in "
                          "every node, one node at a time: on a slow or loaded machine raise "
                          "startup_timeout)")
            return
        if self.phase in WAITING_FOR_PEERS and now > self._deadline:
            self._try_failed(self._timeout_reason())
            return
        if self.phase is Phase.GATHERING and now > self._report_deadline:
            self._try_failed(self._missing_reports(f"within report_timeout = "
                                                   f"{self.report_timeout} s"))
            return
        if self.phase is Phase.CALLING:
            for shard, at in list(self._recall.items()):
                if now >= at:
                    del self._recall[shard]
                    self.io.call_run(shard, self._ident())
        elif self.phase is Phase.PAUSE and now >= self._resume_at:
            self._next_deployment()

    def _missing_reports(self, when: str) -> str:
        missing = sorted(self._gather.want - set(self._gather.got))
        names = ", ".join(f"{self.trainer.scenario.robots[r]}"
                          + (f" (shard {k})" if self.S > 1 else "") for k, r in missing)
        return f"no block report from {names} {when}"

    def _timeout_reason(self) -> str:
        why = f"no result within batch_timeout = {self.batch_timeout} s"
        if self.phase is Phase.GATHERING and self._gather is not None:
            return self._missing_reports(f"(no result within batch_timeout = "
                                         f"{self.batch_timeout} s)")
        if self.phase is Phase.CALLING and self._refusal:
            return f"{why} (a simulator said: {self._refusal})"
        if self.phase is Phase.RUNNING and self.job is not None:
            late = self.job.pieces.missing
            if self.S > 1:
                return f"{why}: no trajectory from shard(s) {late}"
        return why

    # ----- batches -------------------------------------------------------------------------
    def _ident(self) -> tuple:
        return (self.run,) + self.job.ident

    def _next_batch(self) -> None:
        with single_threaded_blas():
            batch = self.trainer.ask()
        self._begin(batch)

    def _begin(self, batch: Batch) -> None:
        self.book.begin(batch.index, batch.size)
        self._t_batch = self.clock()
        self._new_try(batch, 0)

    def _new_try(self, batch: Batch, attempt: int) -> None:
        bounds = split_rows(batch.size, self.S)
        shards = [k for k, (lo, hi) in enumerate(bounds) if hi > lo]
        tr = self.trainer
        job = Try(batch=batch, attempt=attempt, bounds=bounds, shards=shards,
                  pieces=ShardAssembly(bounds))
        if self.robots_mode:
            job.updates = tr.pi2.k
            job.draws = batch.n_samples if batch.index <= tr.K else 0
            job.update = tr.update if tr.update is not None and \
                tr.update.batch == batch.index - 1 else None
        self.job = job
        self._deadline = self.clock() + self.batch_timeout
        self._refusal = ""
        self._started, self._recall = set(), {}
        self.io.send(job)
        if self.robots_mode and self._gathered_batch != batch.index:
            self.phase = Phase.GATHERING
            self._report_deadline = self.clock() + self.report_timeout
            self._gather = _Gather(batch.index, job.updates,
                                   {(k, r) for k in shards for r in range(self.R)})
        else:
            self._call_all()

    def _call_all(self) -> None:
        self.phase = Phase.CALLING
        for shard in self.job.shards:
            self.io.call_run(shard, self._ident())

    # ----- inputs from the graph -----------------------------------------------------------
    def on_run_reply(self, shard: int, ident: tuple, ok: bool, message: str = "") -> None:
        """A simulator's ``run_batch`` reply (``ok``: it started the batch)."""
        if (self.done or self.job is None or ident != self._ident()
                or self.phase is not Phase.CALLING):
            return
        if ok:
            self._started.add(shard)
            if self._started >= set(self.job.shards):
                self.phase = Phase.RUNNING
            return
        self._refusal = message
        self._recall[shard] = self.clock() + RECALL_DELAY

    def on_block(self, shard: int, header, theta: np.ndarray, cov: np.ndarray) -> None:
        """A controller's ``BlockReport`` (header with run, batch, updates, robot)."""
        g = self._gather
        if (self.done or g is None or self.phase is not Phase.GATHERING or header.run != self.run
                or header.batch != g.batch or not 0 <= header.robot < self.R):
            self.ignored += 1
            return
        if header.updates != g.updates:
            self.fail(f"{self.trainer.scenario.robots[header.robot]} reports "
                      f"{header.updates} update(s) for batch {g.batch}, expected {g.updates}")
            return
        key = (shard, header.robot)
        if key not in g.want:
            self.ignored += 1
            return
        g.got[key] = (theta, cov)
        if g.got.keys() < g.want:
            return
        for r in range(self.R):                  # every shard's copy of robot r must agree
            copies = [g.got[(k, r)] for k in self.job.shards]
            theta0, cov0 = copies[0]
            if any(not (np.array_equal(t, theta0) and np.array_equal(c, cov0))
                   for t, c in copies[1:]):
                self.fail(f"the controllers of {self.trainer.scenario.robots[r]} in different "
                          f"shards disagree about its theta after {g.updates} updates")
                return
            self.trainer.pi2.gather(r, g.updates, theta0, cov0, batch=g.batch)
        self._gather = None
        self._gathered_batch = g.batch
        if self._deferred is not None:
            deferred, self._deferred = self._deferred, None
            if not self._record(*deferred):
                return
        self._call_all()

    def on_sim_event(self, shard: int, event: dict) -> None:
        """A simulator's status event (a dict from its JSON)."""
        if self.done or not isinstance(event, dict) or not self.book.matches_event(event):
            return
        kind = event.get("event")
        where = f" (shard {shard})" if self.S > 1 else ""
        if kind == "timeout" and self.phase in (Phase.CALLING, Phase.RUNNING):
            self._try_failed(f"simulator step timeout{where} at step {event.get('step')}: "
                             f"{event.get('reason', 'missing ' + str(event.get('missing')))}")
        elif kind == "refused":
            self.fail(f"the simulator{where} refused batch {self.book.batch}: "
                      f"{event.get('reason')}")

    def on_lost_state(self, shard: int, robot: int) -> None:
        """Controller ``robot`` of shard ``shard`` was respawned and has lost its block
        (``robots``): give it back as of the robot's latest report.
        """
        copies = getattr(self.trainer.pi2, "copies", None)     # GatheredPI2's (robots)
        if self.done or copies is None or not 0 <= robot < self.R:
            self.ignored += 1
            return
        if not copies.has(robot):
            self.ignored += 1
            self.io.log("warning", f"{self.trainer.scenario.robots[robot]} has lost its "
                                   f"exploration block and no report of it is known to give "
                                   f"it back")
            return
        batch, updates, theta, theta_hat, cov, alpha = copies.restore_state(robot)
        tr = self.trainer                          # the rows that batch had (Trainer.ask)
        draws, size = (tr.config.samples, tr.config.samples + 1) if batch <= tr.K else (0, 1)
        self.restores += 1
        self.io.log("warning", f"{self.trainer.scenario.robots[robot]} lost its exploration "
                               f"block (respawned?): giving it back after {updates} update(s)")
        self.io.send_restore(shard, robot, batch, updates, draws, size, theta, theta_hat, cov,
                             alpha)

    def on_refusal(self, who: str, reason: str) -> None:
        """A controller refused (another scenario, or it lost its exploration state)."""
        self.fail(f"{who} refused: {reason}")

    def on_trajectory(self, shard: int, header, x: np.ndarray, u: np.ndarray) -> None:
        """Shard ``shard``'s rows of the batch (header with run, batch, attempt, first_row)."""
        job = self.job
        if (self.done or job is None or not self.book.expects(header, self.T)
                or self.phase not in (Phase.CALLING, Phase.RUNNING)):
            self.ignored += 1
            return
        verdict = job.pieces.offer(shard, header.first_row, x, u)
        if verdict == "malformed":
            lo, hi = job.bounds[shard] if 0 <= shard < self.S else (None, None)
            self._try_failed(f"shard {shard} sent rows {header.first_row}..+{x.shape[0]}, "
                             f"expected {lo}..{hi}")
            return
        if verdict != "complete":
            return
        x, u = job.pieces.assemble()
        self.phase = Phase.IDLE
        if self.status is Status.DEPLOYING:
            self.io.deployment(self.deployed, x, u)
            self.phase, self._resume_at = Phase.PAUSE, self.clock() + self.deploy_pause
            return
        self._told(job.batch, x, u)

    # ----- results -------------------------------------------------------------------------
    def _told(self, batch: Batch, x: np.ndarray, u: np.ndarray) -> None:
        tr = self.trainer
        try:
            with single_threaded_blas():     # no spinning BLAS threads beside the lockstep
                entry = tr.tell(batch, x, u)
        except Exception as e:  # noqa: BLE001 - stop the run cleanly, whatever went wrong
            self.fail(f"batch {batch.index}: {type(e).__name__}: {e}")
            return
        self.io.progress(entry, batch, self.book.tries, self.clock() - self._t_batch)
        if self.robots_mode and tr.pi2.k > min(tr.pi2.reported):
            self._deferred = (batch, x, u, entry)      # needs the robots' theta after it
        elif not self._record(batch, x, u, entry):
            return
        if tr.done:
            self._finish()
        else:
            self._next_batch()

    def _record(self, batch, x, u, entry) -> bool:
        try:
            with single_threaded_blas():
                self.io.record(batch, x, u, entry)
        except Exception as e:  # noqa: BLE001
            self.fail(f"recording iteration {entry['iteration']}: {type(e).__name__}: {e}")
            return False
        return True

    def _finish(self) -> None:
        try:
            # waits for the episodes still being written: one that failed surfaces here
            self.io.close(Status.FINISHED)
        except Exception as e:  # noqa: BLE001 - the run directory says "failed" already
            self.fail(f"closing the run directory: {type(e).__name__}: {e}")
            return
        last = self.trainer.history[-1]
        self.io.log("info", f"training finished: cost {last['cost']:.4f}, robustness "
                            f"{last['robustness']:.4f} (rho_min {self.trainer.scenario.rho_min})")
        if self.deploy:
            self.status = Status.DEPLOYING
            self._next_deployment()
        else:
            self.status = Status.FINISHED
            self.phase = Phase.IDLE

    # ----- failures ------------------------------------------------------------------------
    def _try_failed(self, reason: str) -> None:
        self.phase, self._recall = Phase.IDLE, {}
        if self.status is Status.DEPLOYING:
            self.io.log("warning", f"deployment rollout {self.deployed} failed: {reason}")
            self.phase, self._resume_at = Phase.PAUSE, self.clock() + self.deploy_pause
            return
        batch = self.book.batch
        if not self.book.fail(reason):
            self.fail(f"batch {batch} failed {self.book.tries} time(s), giving up "
                      f"(max_retries = {self.book.max_retries}): {self.book.summary()}")
            return
        self.io.log("warning", f"batch {batch} try {self.book.attempt} failed: {reason}; "
                               f"retry {self.book.attempt} of {self.book.max_retries}")
        self.status, self.phase = Status.RETRYING, Phase.RESETTING
        self._deadline = self.clock() + self.batch_timeout
        self._resets = set()
        self.job.attempt = self.book.attempt             # the identity the replies carry
        for shard in self.job.shards:
            self.io.call_reset(shard, self._ident())

    def on_reset_reply(self, shard: int, ident: tuple) -> None:
        """A simulator's ``reset`` reply."""
        if (self.done or self.phase is not Phase.RESETTING or self.job is None
                or ident != self._ident()):
            return
        self._resets.add(shard)
        if self._resets >= set(self.job.shards):
            self.status = Status.RUNNING
            self._new_try(self.job.batch, self.book.attempt)

    def fail(self, reason: str) -> None:
        """Stop the run as ``failed`` (idempotent)."""
        if self.done:
            return
        self.error = reason
        self.status, self.phase = Status.FAILED, Phase.IDLE
        self.io.log("error", f"run {self.run} stops: {reason}")
        self._flush_deferred()
        self.io.close(Status.FAILED)

    def _flush_deferred(self) -> None:
        """Record an entry still waiting for the robots' reports with what is known (its
        episode is complete; ``theta.npz`` then holds the last reported ``theta``).
        """
        if self._deferred is not None:
            deferred, self._deferred = self._deferred, None
            try:
                self.io.record(*deferred)
            except Exception as e:  # noqa: BLE001 - the run is stopping anyway
                self.io.log("error", f"recording iteration {deferred[3]['iteration']}: "
                                     f"{type(e).__name__}: {e}")

    def interrupt(self) -> None:
        """Stop the run as ``interrupted`` (Ctrl-C, shutdown); keeps a finished run's status."""
        if self.done or self.status is Status.DEPLOYING:
            return
        self.status, self.phase = Status.INTERRUPTED, Phase.IDLE
        self._flush_deferred()
        self.io.close(Status.INTERRUPTED)

    # ----- deployment ----------------------------------------------------------------------
    def _next_deployment(self) -> None:
        tr = self.trainer
        self.deployed += 1
        index = tr.K + 1 + self.deployed
        if self.robots_mode:
            batch = Batch(index=index, theta=None, n_samples=1, lam=0.0, rows=1)
        else:
            theta = tr.pi2.theta[None].copy()
            batch = Batch(index=index, theta=theta, n_samples=1, lam=0.0)
        self._begin(batch)
