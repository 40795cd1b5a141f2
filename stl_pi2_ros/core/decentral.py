r"""Learning on the robots (``learning: robots``): each robot owns its part of PI^2.

PI^2's update is separable over robots once the sample weights are known (see
``pi2.Exploration``): robot ``r`` keeps its mean ``theta_r (T, 2)``, its covariance blocks
``(T, 2, 2)``, its Nesterov point and its sampler (``streams.sampler_rng(seed, r)``), draws its
own ``N`` samples, and given the ``N`` weights ``w`` and the restart flag of an iteration applies

.. math:: \theta_{r,t} \leftarrow \sum_i w_i \tilde\theta_{r,t,i}

and the matching covariance update itself. The learner only scores the batch
(``runner.Trainer``), so per iteration it sends ``N + 1`` numbers instead of the
``B x T x 2`` feedforward of every robot.

Two plain classes, tested without ROS:

* ``RobotLearner``: a controller's side. ``prepare`` turns the learner's per-batch
  instruction (batch index, how many samples to draw, how many rows, the previous iteration's
  weights) into the robot's parameters and feedforward of that batch, idempotently (a retried
  batch gets the same rows, the weights are applied once).
* ``GatheredPI2``: the learner's side, in place of ``PI2``: the penalty schedule, the weights
  (``weigh``), the count of updates, and the ``theta`` and covariance the robots report
  (for ``theta.npz``, the summary and the recordings).

Symbols as in ``pi2``: ``theta`` ``(T, 2)`` per robot, ``w`` ``(N,)``, ``cov`` ``(T, 2, 2)``.
"""

from __future__ import annotations

import numpy as np

from .pi2 import PI2, Exploration, PI2Config
from .streams import sampler_rng


def robot_columns(scenario) -> list[list[int]]:
    """The input columns of each robot of a ``Scenario``, ``[[0, 1], [2, 3], ...]`` (inputs stack
    the robots).
    """
    d = scenario.m // scenario.R
    return [list(range(d * r, d * (r + 1))) for r in range(scenario.R)]


class SyncError(RuntimeError):
    """A robot's learner got an instruction that does not follow from its state."""


class RobotLearner:
    """The exploration block of robot ``r`` and the parameters of the batch it prepared.

    Parameters
    ----------
    T : int
        Steps per rollout.
    robot : int
        0-based robot index (its sample stream).
    config : PI2Config
        The run's settings (``cov_init``, ``cov_min``, ``sample_cov``, ``cov_center``,
        ``nesterov``).
    """

    def __init__(self, T: int, robot: int, config: PI2Config):
        self.T = int(T)
        self.robot = int(robot)
        self.config = config
        self.key: tuple[int, int] | None = None        # (run, seed) of the current run
        self.block: Exploration | None = None
        self.updates = 0                              # weights applied so far
        self.batch: int | None = None                 # index of the prepared batch
        self.theta: np.ndarray | None = None          # (B, T, 2) parameters of that batch
        self.kff: np.ndarray | None = None            # (B, T, 2) = cumsum(theta) along time
        self._samples: np.ndarray | None = None

    def _start(self, run: int, seed: int) -> None:
        self.key = (int(run), int(seed))
        self.block = Exploration(np.zeros((self.T, 2)), self.config,
                                 sampler_rng(seed, self.robot))
        self.updates = 0
        self.batch = None
        self._samples = None

    def prepare(self, run: int, seed: int, batch: int, draws: int, size: int, updates: int,
                w: np.ndarray | None = None, restart: bool = False) -> bool:
        """Get the parameters of batch ``batch`` ready; True if they are new.

        Parameters
        ----------
        run, seed : int
            A new ``(run, seed)``, or batch 1 again, starts afresh from ``theta = 0``.
        batch : int
            The batch index.
        draws : int
            Samples to draw (rows ``0..draws-1``); the other ``size - draws`` rows are the
            mean ``theta``.
        size : int
            Rows of the batch, ``B``.
        updates : int
            Updates the block must have applied before drawing. One more than it has: apply
            ``w``, the weights of the previous batch's samples, first.
        w : (N,) array or None
        restart : bool
            The previous iteration's adaptive-restart decision.

        Raises
        ------
        SyncError
            If ``updates`` is neither the block's count nor one more, or weights are missing or
            do not fit the samples they weigh.
        """
        if self.key != (run, seed) or (batch == 1 and self.batch not in (None, 1)):
            self._start(run, seed)
        if batch == self.batch:
            return False                                # a retry: the same rows again
        if updates == self.updates + 1:
            if w is None or self._samples is None or len(w) != self._samples.shape[0]:
                have = None if self._samples is None else self._samples.shape[0]
                raise SyncError(f"robot {self.robot}: update {updates} needs the weights of "
                                f"the {have} samples of batch {self.batch}, got "
                                f"{None if w is None else len(w)} weights")
            self.block.apply(self._samples, np.asarray(w, dtype=float), restart=restart)
            self.updates += 1
        elif updates != self.updates:
            raise SyncError(f"robot {self.robot}: batch {batch} expects {updates} update(s) "
                            f"applied, this robot has {self.updates} (was it restarted "
                            f"mid-run? its exploration state is lost)")
        if not 0 <= draws <= size or size < 1:
            raise SyncError(f"robot {self.robot}: batch {batch} of {size} rows with {draws} "
                            f"samples")
        self._samples = self.block.ask(draws) if draws else None
        mean = np.broadcast_to(self.block.theta, (size - draws, self.T, 2))
        self.theta = mean.copy() if not draws else np.concatenate([self._samples, mean])
        self.kff = np.cumsum(self.theta, axis=1)
        self.batch = int(batch)
        return True

    def report(self) -> tuple[int, np.ndarray, np.ndarray]:
        """``(updates, theta (T, 2), cov (T, 2, 2))`` of the block now."""
        return self.updates, self.block.theta.copy(), self.block.cov.copy()


class GatheredPI2:
    """What the learner knows of PI^2 when the robots hold it (``learning: robots``).

    Has the parts of ``PI2`` the trainer and the recorder use: ``lam``, ``weigh``,
    ``tell_weights`` (counts the update; the robots apply it), ``k``, ``restarts``, and
    ``theta`` ``(T, m)`` and ``cov`` ``(T, m, m)`` (block diagonal) as the robots last reported
    them (``gather``). Before any report they are the initial ``0`` and ``cov_init I``.

    Parameters
    ----------
    scenario : Scenario
    config : PI2Config
    """

    def __init__(self, scenario, config: PI2Config):
        self.config = config
        self.shape = (scenario.T, scenario.m)
        self.groups = [np.asarray(g) for g in robot_columns(scenario)]
        self.k = 0
        self.restarts = 0
        self._lam = config.lam_values()
        self.last_h = config.h
        T = scenario.T
        self._theta = np.zeros(self.shape)
        self._cov = np.zeros((T, scenario.m, scenario.m))
        for g in self.groups:
            self._cov[:, g[:, None], g[None, :]] = config.cov_init * np.eye(len(g))
        #: updates each robot has reported (0 before any report)
        self.reported = [0] * len(self.groups)

    @property
    def done(self) -> bool:
        return self.k >= self.config.iterations

    # the same schedule (a dual lam sets it) and the same weights (fixed or ESS temperature)
    # as the central PI2: both only read config, k and _lam, and write last_h
    lam = PI2.lam
    weigh = PI2.weigh

    def prefetch(self, on: bool = True) -> None:
        """Nothing to draw ahead: the robots sample (``PI2.prefetch``)."""

    def tell_weights(self, samples, w: np.ndarray, *, restart: bool = False) -> None:
        """Count an update (``samples`` is None: the robots hold them)."""
        if restart:
            self.restarts += 1
        self.k += 1

    def gather(self, robot: int, updates: int, theta: np.ndarray, cov: np.ndarray) -> None:
        """Take robot ``robot``'s report: its ``theta (T, 2)`` and ``cov (T, 2, 2)`` after
        ``updates`` updates.
        """
        g = self.groups[robot]
        self._theta[:, g] = theta
        self._cov[:, g[:, None], g[None, :]] = cov
        self.reported[robot] = int(updates)

    @property
    def theta_updates(self) -> int:
        """Updates behind ``theta`` and ``cov`` (what every robot has reported)."""
        return min(self.reported)

    @property
    def theta(self) -> np.ndarray:
        return self._theta.copy()

    @property
    def cov(self) -> np.ndarray:
        return self._cov.copy()
