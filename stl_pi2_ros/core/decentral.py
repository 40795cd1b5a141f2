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
* ``BlockCopies``: the learner's copies of the robots' last reports, from which a controller
  that died (and was respawned) gets its whole block back (``RobotLearner.restore``): the
  reports give ``theta`` and the covariance, Nesterov's point and ``alpha`` follow from the
  last two ``theta`` and the restart flags (``pi2.nesterov_step``), and the generator state
  from the seed and the number of draws (each batch of samples draws ``(N, T, 2)`` normals).

Symbols as in ``pi2``: ``theta`` ``(T, 2)`` per robot, ``w`` ``(N,)``, ``cov`` ``(T, 2, 2)``.
"""

from __future__ import annotations

import numpy as np

from .pi2 import PI2, Exploration, PI2Config, nesterov_step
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
                w: np.ndarray | None = None, restart: bool = False) -> bool | None:
        """Get the parameters of batch ``batch`` ready; True if they are new, False for the
        batch already prepared (a retry: the same rows), None for an older batch of the run
        (stale: a late or replayed instruction, ignored; nothing changes).

        Parameters
        ----------
        run, seed : int
            A new ``(run, seed)`` starts afresh from ``theta = 0`` (a learner that starts a
            run draws a new run id).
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
        w : (N,) array, (R, N) or its flattening (R N,) (``weighting: per_robot``: row
            ``robot`` is this robot's), or None
        restart : bool
            The previous iteration's adaptive-restart decision.

        Raises
        ------
        SyncError
            If ``updates`` is neither the block's count nor one more, or weights are missing or
            do not fit the samples they weigh.
        """
        if self.key != (run, seed):
            self._start(run, seed)
        if self.batch is not None and batch < self.batch:
            return None                                 # stale: the block has moved on
        if batch == self.batch:
            return False                                # a retry: the same rows again
        w = None if w is None else self._own_weights(np.asarray(w, dtype=float))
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

    def _own_weights(self, w: np.ndarray) -> np.ndarray:
        """This robot's weights: ``w (N,)`` itself, or its row of ``weighting: per_robot``'s
        ``(R, N)``, given as such or flattened robot-major (``(R N,)``, as a ``RobotUpdate``
        carries it: its payload has one axis).
        """
        n = None if self._samples is None else self._samples.shape[0]
        if w.ndim == 1 and n and w.size != n and w.size % n == 0:
            w = w.reshape(-1, n)
        if w.ndim == 2:
            if not 0 <= self.robot < w.shape[0]:
                raise SyncError(f"robot {self.robot}: per-robot weights of {w.shape[0]} robots")
            return w[self.robot]
        return w

    def report(self) -> tuple[int, np.ndarray, np.ndarray]:
        """``(updates, theta (T, 2), cov (T, 2, 2))`` of the block now."""
        return self.updates, self.block.theta.copy(), self.block.cov.copy()

    def restore(self, run: int, seed: int, batch: int, updates: int, draws: int, size: int,
                theta: np.ndarray, theta_hat: np.ndarray, cov: np.ndarray,
                alpha: float) -> None:
        """Become the block that prepared batch ``batch`` after ``updates`` updates, as it was.

        ``theta``, ``theta_hat``, ``cov`` and ``alpha`` are the block's after ``updates``
        updates (``BlockCopies.restore_state``); its generator is the seed's, advanced past
        the ``updates`` earlier batches' draws (each ``(draws, T, 2)`` standard normals, the
        calls ``Exploration.ask`` makes); then batch ``batch``'s samples are drawn again. A
        later ``prepare`` goes on as if the block had never stopped.

        Raises
        ------
        SyncError
            If the arrays do not have the block's shapes.
        """
        T = self.T
        if (np.shape(theta) != (T, 2) or np.shape(theta_hat) != (T, 2)
                or np.shape(cov) != (T, 2, 2) or not 0 <= draws <= size or updates < 0):
            raise SyncError(f"robot {self.robot}: a restore of shapes {np.shape(theta)}, "
                            f"{np.shape(theta_hat)}, {np.shape(cov)} with {draws} of {size} "
                            f"rows after {updates} updates")
        self._start(run, seed)
        b = self.block
        if draws:
            z = b.normals_buffer(draws)
            for _ in range(updates):                  # the earlier batches' draws
                b.rng.standard_normal(out=z)
        b.theta = np.array(theta, dtype=float)
        b.theta_hat = np.array(theta_hat, dtype=float)
        b.cov = np.array(cov, dtype=float)
        b.alpha = float(alpha)
        self.updates = int(updates)
        self._samples = b.ask(draws) if draws else None
        mean = np.broadcast_to(b.theta, (size - draws, T, 2))
        self.theta = mean.copy() if not draws else np.concatenate([self._samples, mean])
        self.kff = np.cumsum(self.theta, axis=1)
        self.batch = int(batch)


class BlockCopies:
    """The learner's copies of what the robots reported, enough to rebuild any robot's block.

    ``add`` takes every robot's report of a batch (its ``theta`` and ``cov`` after ``updates``
    updates); ``told`` the restart flag of each update, in order. ``restore_state(r)`` is robot
    ``r``'s block after its latest reported update: the reported ``theta`` and ``cov``, and
    Nesterov's ``theta_hat`` and ``alpha`` recomputed from the last two reported ``theta``
    (``pi2.nesterov_step``, the formula the robot ran: the same bits).

    Parameters
    ----------
    R : int
        Robots.
    T : int
    config : PI2Config
    """

    def __init__(self, R: int, T: int, config: PI2Config):
        self.config = config
        self.T = int(T)
        #: per robot: {updates: (theta, cov)} of its last two reports
        self.reports: list[dict] = [{} for _ in range(R)]
        #: the batch each robot's latest report was made for
        self.batch = [0] * R
        #: restart flag of update 1, 2, ...
        self.restarts: list[bool] = []

    def add(self, robot: int, batch: int, updates: int, theta: np.ndarray,
            cov: np.ndarray) -> None:
        got = self.reports[robot]
        got[int(updates)] = (np.array(theta, dtype=float), np.array(cov, dtype=float))
        for u in [u for u in got if u < updates - 1]:
            del got[u]
        self.batch[robot] = int(batch)

    def told(self, restart: bool) -> None:
        """The restart flag of the next update (in the order of the updates)."""
        self.restarts.append(bool(restart))

    def has(self, robot: int) -> bool:
        return bool(self.reports[robot])

    def state(self) -> tuple[dict, dict]:
        """``(scalars, arrays)`` for a checkpoint (``GatheredPI2.state``)."""
        arrays = {}
        for r, got in enumerate(self.reports):
            for u, (theta, cov) in got.items():
                arrays[f"r{r}.u{u}.theta"], arrays[f"r{r}.u{u}.cov"] = theta.copy(), cov.copy()
        return ({"batch": list(self.batch), "restarts": list(self.restarts),
                 "updates": [sorted(got) for got in self.reports]}, arrays)

    def restore(self, scalars: dict, arrays: dict) -> None:
        """Put back what ``state`` returned."""
        self.batch = [int(b) for b in scalars["batch"]]
        self.restarts = [bool(v) for v in scalars["restarts"]]
        self.reports = [{int(u): (np.array(arrays[f"r{r}.u{u}.theta"]),
                                  np.array(arrays[f"r{r}.u{u}.cov"])) for u in us}
                        for r, us in enumerate(scalars["updates"])]

    def restore_state(self, robot: int) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray,
                                                 float]:
        """``(batch, updates, theta (T, 2), theta_hat (T, 2), cov (T, 2, 2), alpha)`` of
        robot ``robot``'s block after its latest reported update ``updates``, made for batch
        ``batch``.

        Raises
        ------
        KeyError
            Without a report of that robot, or without the report before it (``updates > 0``).
        """
        got = self.reports[robot]
        u = max(got)
        theta, cov = got[u]
        alpha = 1.0
        for restart in self.restarts[:max(u - 1, 0)]:       # alpha before the last update
            alpha = nesterov_step(theta, theta, alpha, restart=restart,
                                  nesterov=self.config.nesterov)[1]
        if u == 0:
            return self.batch[robot], 0, theta, theta.copy(), cov, 1.0
        theta_old = got[u - 1][0] if u - 1 in got else None
        if theta_old is None:
            if u - 1 != 0:
                raise KeyError(f"robot {robot}: no report after {u - 1} updates")
            theta_old = np.zeros_like(theta)                # theta^(0) = 0
        theta_hat, alpha = nesterov_step(theta, theta_old, alpha, restart=self.restarts[u - 1],
                                         nesterov=self.config.nesterov)
        return self.batch[robot], u, theta, theta_hat, cov, alpha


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
        #: the robots' last reports and the restart flags: a lost block is rebuilt from them
        self.copies = BlockCopies(len(self.groups), T, config)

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
        self.copies.told(restart)

    def gather(self, robot: int, updates: int, theta: np.ndarray, cov: np.ndarray,
               batch: int | None = None) -> None:
        """Take robot ``robot``'s report: its ``theta (T, 2)`` and ``cov (T, 2, 2)`` after
        ``updates`` updates, made for batch ``batch`` (default ``updates + 1``).
        """
        self.copies.add(robot, updates + 1 if batch is None else batch, updates, theta, cov)
        g = self.groups[robot]
        self._theta[:, g] = theta
        self._cov[:, g[:, None], g[None, :]] = cov
        self.reported[robot] = int(updates)

    def state(self) -> tuple[dict, dict]:
        """``(scalars, arrays)`` as ``PI2.state``: the counts, ``last_h``, the schedule and what
        the robots last reported (``theta``, ``cov``, ``reported``).
        """
        c_scalars, c_arrays = self.copies.state()
        return ({"k": self.k, "restarts": self.restarts, "reported": list(self.reported),
                 "last_h": np.asarray(self.last_h, dtype=float).tolist(), "copies": c_scalars},
                {"lam": self._lam.copy(), "theta": self._theta.copy(), "cov": self._cov.copy(),
                 **{f"copies.{k}": v for k, v in c_arrays.items()}})

    def restore(self, scalars: dict, arrays: dict) -> None:
        """Put back what ``state`` returned."""
        if np.shape(arrays["theta"]) != self.shape or np.shape(arrays["cov"]) != self._cov.shape:
            raise ValueError(f"GatheredPI2.restore: theta {np.shape(arrays['theta'])} and cov "
                             f"{np.shape(arrays['cov'])}, expected {self.shape} and "
                             f"{self._cov.shape}")
        self.k, self.restarts = int(scalars["k"]), int(scalars["restarts"])
        self.reported = [int(v) for v in scalars["reported"]]
        h = np.asarray(scalars["last_h"], dtype=float)
        self.last_h = float(h) if h.ndim == 0 else h
        self._lam = np.array(arrays["lam"], dtype=float)
        self._theta = np.array(arrays["theta"], dtype=float)
        self._cov = np.array(arrays["cov"], dtype=float)
        self.copies.restore(scalars["copies"], {k[7:]: v for k, v in arrays.items()
                                                if k.startswith("copies.")})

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
