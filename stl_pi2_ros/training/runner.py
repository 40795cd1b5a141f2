"""The training loop, shared by ``stl-pi2 train`` and the ROS learner node.

``Trainer`` is the protocol both use: ``ask()`` returns the next ``Batch`` (the parameter
samples of an iteration plus the current mean policy, or the final mean alone), whoever
simulates it hands the states and inputs back with ``tell(batch, x, u)``. ``train`` runs that
loop with the one-process compiled rollout; the learner node runs it through the node graph.

Batch layout: iteration ``k = 1..K`` simulates ``B = N + 1`` rollouts, rows ``0..N-1`` the
samples drawn around ``theta_hat^(k-1)`` (with process noise) and row ``N`` the mean
``theta^(k-1)`` without noise, which gives the history entry of iteration ``k - 1`` for free.
Batch ``K + 1`` is the final mean alone.

Randomness: parameter samples come from ``SeedSequence(seed, spawn_key=(0,))`` with
``cov_structure: full``, and robot ``r``'s (0-based) from ``SeedSequence(seed, spawn_key=(3, r))``
with ``per_robot``; the noise of row ``i`` of batch ``k`` from
``SeedSequence(seed, spawn_key=(1, k, i))``, so any process that knows the seed, the batch index
and its rows draws the same noise (a simulator holding any shard of the batch does) and any
process that knows the seed and its robot draws the same samples (a robot's controller).

Where the samples live (``learning``): ``'central'`` (the paper, ``stl-pi2 train``): this
trainer's ``PI2`` draws and updates every robot's parameters. ``'robots'``: each robot's
controller owns its exploration block (``decentral.RobotLearner``) and the trainer only scores
the batch and computes the weights and the restart flag (``Trainer.update``); it implies
``cov_structure: per_robot`` and its ``pi2`` is a ``decentral.GatheredPI2`` that holds what the
robots report. Both give the same numbers given the same samples.

History entry ``k`` (``k = 0..K``) describes ``theta^(k)``: its noise-free ``cost``,
``robustness`` and ``subtask_robustness``, the ``lam`` of the iteration that produced it (0 for
the initial policy), statistics of that iteration's sample objectives ``J`` and costs ``C``,
and the wall time since the start.
"""

from __future__ import annotations

import copy
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

try:                                 # optional: rosdep has no key for it, pip installs it
    from threadpoolctl import threadpool_limits
except ImportError:                  # pragma: no cover
    threadpool_limits = None

from . import deployment, memory
from ..core.adapt import Adaptation
from ..core.costtogo import step_objective
from ..core.credit import local_objective
from ..errors import ConfigError
from ..core.decentral import GatheredPI2, robot_columns
from ..core.options import (CovStructure, FunnelAdapt, Learning, Temperature, TrainUnder,
                            Weighting)
from ..core.pi2 import PI2, penalty, risk_scores
from ..core.streams import (fixed_noise_rng, fixed_offset_rng, noise_rng, offset_rng,
                            sampler_rng)
from ..scenario.loader import Scenario


@contextmanager
def single_threaded_blas():
    """Run BLAS single-threaded while the numba kernels use the cores.

    OpenBLAS threads keep spinning after a call and steal the cores from the parallel rollout
    that follows; limiting them made a training run 30 % faster on 2 cores.
    """
    if threadpool_limits is None:
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


@contextmanager
def one_thread():
    """The numba kernels and BLAS on one thread for the duration; restores numba's count.

    For one of several parallel jobs (``experiments.sweep``, ``stl-pi2 evaluate --jobs``): the
    jobs use the cores, not each job's threads.
    """
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        with single_threaded_blas():
            yield
    finally:
        numba.set_num_threads(before)


def make_pi2(scenario: Scenario, config, seed: int) -> PI2:
    """The ``PI2`` of a run: one exploration block, or one per robot (``cov_structure``)."""
    theta0 = np.zeros((scenario.T, scenario.m))
    if config.cov_structure is CovStructure.PER_ROBOT:
        return PI2(theta0, config, [sampler_rng(seed, r) for r in range(scenario.R)],
                   groups=robot_columns(scenario))
    return PI2(theta0, config, sampler_rng(seed))


#: Settings of ``learning`` (the values of ``core.options.Learning``).
LEARNING = tuple(Learning.choices())


def learning_config(config, learning, explicit_cov_structure: str | None = None):
    """The ``PI2Config`` a run with ``learning`` uses: ``'robots'`` implies ``per_robot``.

    Parameters
    ----------
    config : PI2Config
    learning : {'central', 'robots'}
    explicit_cov_structure : str or None
        The ``cov_structure`` the user wrote (scenario file or ``--set``), None if unset.

    Raises
    ------
    ConfigError
        For another ``learning``, or ``learning: robots`` with an explicit ``full``.
    """
    if Learning.parse(learning, "learning") is Learning.CENTRAL:
        return config
    if explicit_cov_structure not in (None, CovStructure.PER_ROBOT):
        raise ConfigError(
            f"learning = 'robots' needs pi2.cov_structure = 'per_robot' (each robot owns its "
            f"covariance block), but pi2.cov_structure = {explicit_cov_structure!r} was set "
            f"explicitly; remove it or set it to 'per_robot'")
    if config.weighting is Weighting.PER_STEP or config.funnel_adapt is not FunnelAdapt.OFF:
        raise ConfigError(
            f"learning = 'robots' broadcasts one weight per sample and the robots keep the "
            f"scenario's funnels: pi2.weighting = {config.weighting!r} and pi2.funnel_adapt = "
            f"{config.funnel_adapt!r} need learning = 'central' (or 'trajectory' or 'per_robot', "
            f"and 'off')")
    return config.with_overrides(cov_structure=CovStructure.PER_ROBOT)


@dataclass(eq=False)
class Batch:
    """One batch of rollouts to simulate.

    Attributes
    ----------
    index : int
        1..K for training iterations, K + 1 for the final evaluation.
    theta : (B, T, m) array
    n_samples : int
        Rows ``0..n_samples-1`` are samples (noisy); the last row is the mean (noise-free).
    lam : float
        Penalty weight of this iteration.
    """

    index: int
    theta: np.ndarray | None
    n_samples: int
    lam: float
    #: number of rollouts when ``theta`` is None (``learning: robots``: the robots hold it)
    rows: int = 0
    #: ``risk.draws`` ``D``: rows ``i D .. (i + 1) D - 1`` are sample ``i``'s draws, so
    #: ``n_samples = N D``; the rows after them are the mean's
    draws: int = 1

    @property
    def size(self) -> int:
        return self.theta.shape[0] if self.theta is not None else self.rows

    @cached_property
    def kff(self) -> np.ndarray | None:
        """Feedforward ``cumsum(theta)`` along time, ``(B, T, m)``; built on first use only.

        The one-process rollout sums it itself (``Model.rollout(..., cumulative=True)``); the
        central graph's learner sends it to the controllers.
        """
        return None if self.theta is None else np.cumsum(self.theta, axis=1)


def rows_noise(scenario: Scenario, seed: int, index: int, n_samples: int, lo: int,
               hi: int) -> np.ndarray | None:
    """Process noise ``(hi - lo, T, n)`` of rows ``lo..hi-1`` of batch ``index``.

    Rows ``0..n_samples-1`` are noisy, each from its own stream ``noise_rng(seed, index, row)``,
    so the noise of a row does not depend on how the batch is split across simulators; the
    other rows (the mean) are noise-free. None without noise, or when no row is noisy.
    """
    if not scenario.has_noise or min(hi, n_samples) <= lo:
        return None
    w = np.zeros((hi - lo, scenario.T, scenario.n))
    for row in range(lo, min(hi, n_samples)):
        w[row - lo] = scenario.noise(1, noise_rng(seed, index, row))[0]
    return w


def batch_noise(scenario: Scenario, seed: int, batch: Batch) -> np.ndarray | None:
    """The process noise of a batch, ``(B, T, n)``, zero on the mean row; None without noise."""
    return rows_noise(scenario, seed, batch.index, batch.n_samples, 0, batch.size)


def rows_draws(scenario: Scenario, conditions, seed: int, index: int, n_samples: int, lo: int,
               hi: int):
    """Starts and noise of rows ``lo..hi-1`` of batch ``index``: ``(x0, noise)``.

    ``conditions`` None (``train_under: nominal``): ``(None, rows_noise(...))``, the scenario's
    start and process noise. A ``Conditions``: each sample row ``r < n_samples`` draws its
    start offset from ``offset_rng(seed, index, r)`` and its noise from ``noise_rng(seed,
    index, r)``; the mean's rows ``r = n_samples + j`` the fixed draw ``j``
    (``fixed_offset_rng(seed, j)``, ``fixed_noise_rng(seed, j)``, the same in every batch).
    Each row from its own streams, so any split of a batch across simulators gets the same
    numbers. ``x0 (hi - lo, n)`` or None, ``noise (hi - lo, T, n)`` or None.
    """
    if conditions is None:
        return None, rows_noise(scenario, seed, index, n_samples, lo, hi)
    R, T = scenario.R, scenario.T
    offset = conditions.start_offset > 0
    noisy = bool(np.any(conditions.noise_per_robot(R) > 0))
    x0 = np.empty((hi - lo, scenario.n)) if offset else None
    w = np.empty((hi - lo, T, scenario.n)) if noisy else None
    for row in range(lo, hi):
        if row < n_samples:
            r_off, r_w = offset_rng(seed, index, row), noise_rng(seed, index, row)
        else:
            r_off, r_w = fixed_offset_rng(
                seed, row - n_samples), fixed_noise_rng(seed, row - n_samples)
        if offset:
            x0[row - lo] = scenario.x0 + conditions.offsets(r_off, 1, R)[0]
        if noisy:
            w[row - lo] = conditions.noise(r_w, 1, T, R)[0]
    return x0, w


@dataclass
class TrainResult:
    """Outcome of ``train``: the learned ``theta`` (T, m), the history and the final rollout."""

    scenario: Scenario
    base_law: str
    seed: int
    theta: np.ndarray
    history: list[dict]
    trajectory: tuple[np.ndarray, np.ndarray]
    final: dict = field(default_factory=dict)
    pi2_config: object = None


@dataclass(eq=False)
class Scores:
    """What the trainer makes of a simulated batch: per-rollout cost and robustness."""

    C: np.ndarray             #: cost ``(B,)``
    rho: np.ndarray           #: robustness ``(B,)``
    sub: np.ndarray           #: subtask robustness ``(B, number of subtasks)``
    rho_psi: np.ndarray       #: psi robustness traces ``(B, T+1, number of subtasks)``


@dataclass(eq=False)
class Update:
    """What every exploration block needs to update itself after a batch of samples.

    ``w (N,)`` are the sample weights (``(R, N)``, a row per robot, with ``weighting:
    per_robot``) and ``restart`` the adaptive-restart decision of the
    iteration ``batch`` (1..K); ``lam`` is its penalty weight (for the record).
    """

    batch: int
    w: np.ndarray
    restart: bool
    lam: float


class Trainer:
    """Ask/tell driver of a whole training run (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    base_law : str or None
        'ppc', 'lin' or 'none'; None uses the scenario's.
    seed : int
    learning : {'central', 'robots'}
        ``'robots'``: the samples live on the robots; ``ask`` returns batches without
        ``theta`` and ``tell`` only computes the ``Update`` (``self.update``), which the robots
        apply; ``self.pi2`` is a ``decentral.GatheredPI2`` the caller fills with what the
        robots report (``gather``).
    explicit_cov_structure : str or None
        The ``cov_structure`` the user set explicitly (see ``learning_config``).
    **pi2_overrides
        Replace fields of the scenario's ``PI2Config`` (e.g. ``iterations``, ``samples``).

    Raises
    ------
    ConfigError
        For a bad override, or a run whose arrays would not fit in the memory available
        (``memory.check``), before anything large is allocated.
    """

    def __init__(self, scenario: Scenario, *, base_law=None, seed: int = 0,
                 learning: Learning | str = Learning.CENTRAL,
                 explicit_cov_structure: str | None = None,
                 **pi2_overrides):
        self.scenario = scenario
        self.law = scenario.law(base_law)
        self.seed = int(seed)
        config = scenario.pi2.with_overrides(**pi2_overrides)
        if explicit_cov_structure is None and pi2_overrides.get("cov_structure") is not None:
            explicit_cov_structure = pi2_overrides["cov_structure"]
        self.learning = Learning.parse(learning, "learning")
        self.config = learning_config(config, self.learning, explicit_cov_structure)
        #: the deployment conditions the rollouts run under (``train_under``), else None
        self.conditions = None
        #: latency in steps of every rollout (``train_under: deployment``)
        self.latency = 0
        if self.config.train_under is TrainUnder.DEPLOYMENT:
            if scenario.deployment is None:
                raise ConfigError(f"pi2.train_under = 'deployment' needs a deployment: section "
                                  f"in the scenario {scenario.source or scenario.name}")
            self.conditions = scenario.deployment
            self.latency = self.conditions.latency_steps(scenario.dt)
        #: ``D``, rollouts per sample; the mean's rows: 1 (nominal), else ``D`` fixed draws
        self.draws = self.config.risk_draws
        self.mean_rows = 1 if self.conditions is None else self.draws
        if self.learning is Learning.ROBOTS and self.draws > 1:
            raise ConfigError(f"pi2.risk.draws = {self.draws} repeats each sample's rows, which "
                              f"the robots' own samplers do not: it needs learning = 'central'")
        memory.check(memory.estimate(scenario.T, scenario.n, len(scenario.subtasks),
                                     self.config.samples * self.draws + self.mean_rows - 1,
                                     noise=scenario.has_noise or self.conditions is not None))
        if self.learning is Learning.ROBOTS:
            self.pi2 = GatheredPI2(scenario, self.config)
        else:
            self.pi2 = make_pi2(scenario, self.config, self.seed)
        #: lam_schedule dual and funnel_adapt; ``self.scenario`` is the funnel in use
        self.adaptation = Adaptation(scenario, self.config)
        self.history: list[dict] = []
        self.next_index = 1
        self._t0 = time.perf_counter()
        self._pending: dict | None = None       # sample statistics awaiting the mean's rollout
        self.last_samples: tuple[np.ndarray, np.ndarray] | None = None
        #: the samples (x, u) of the iteration that produced the latest history entry
        self.entry_samples: tuple[np.ndarray, np.ndarray] | None = None
        self.trajectory: tuple[np.ndarray, np.ndarray] | None = None
        self.entry_theta: np.ndarray = self.pi2.theta.copy()
        self.entry_scenario: Scenario = scenario
        #: the ``Update`` of the latest told batch of samples (None after the final batch)
        self.update: Update | None = None

    @property
    def K(self) -> int:
        return self.config.iterations

    @property
    def remote(self) -> bool:
        """Whether the robots hold the samples (``learning: robots``)."""
        return self.learning is Learning.ROBOTS

    @property
    def done(self) -> bool:
        return self.next_index > self.K + 1

    def ask(self) -> Batch:
        """The next batch to simulate (without ``theta`` when the robots hold it)."""
        if self.done:
            raise RuntimeError("training is finished; no batch left to ask for")
        k = self.next_index
        if k == 1:
            self._t0 = time.perf_counter()      # wall_s counts from the first batch
        N = self.config.samples if k <= self.K else 0
        lam = self.pi2.lam if k <= self.K else 0.0
        D, Dm = self.draws, self.mean_rows
        if self.remote:
            return Batch(index=k, theta=None, n_samples=N, lam=lam, rows=N + Dm)
        mean = self.pi2.theta
        if not N:
            return Batch(index=k, theta=np.repeat(mean[None], Dm, axis=0), n_samples=0, lam=lam,
                         draws=D)
        # the sampler writes the samples straight into the batch (no concatenation copy); the
        # rollout kernel sums the feedforward itself (Batch.kff builds it only when asked)
        theta = np.empty((N * D + Dm,) + mean.shape)
        if D == 1:
            self.pi2.ask(out=theta[:N])
        else:                                   # sample i on rows i D .. (i + 1) D - 1
            theta[:N * D] = np.repeat(self.pi2.ask(), D, axis=0)
        theta[N * D:] = mean
        return Batch(index=k, theta=theta, n_samples=N * D, lam=lam, draws=D)

    def draws_of(self, batch: Batch, lo: int = 0, hi: int | None = None):
        """Starts and noise ``(x0, noise)`` of rows ``lo..hi-1`` of ``batch`` (``rows_draws``)."""
        return rows_draws(self.scenario, self.conditions, self.seed, batch.index,
                          batch.n_samples, lo, batch.size if hi is None else hi)

    def score(self, x: np.ndarray, u: np.ndarray) -> Scores:
        """Cost and robustness of every rollout of ``x (B, T+1, n)``, ``u (B, T, m)``."""
        s = self.scenario
        rho_psi, sub, rho = s.task.evaluate(x)           # one kernel pass for all three
        return Scores(C=s.cost(x, u, rho_psi=rho_psi), rho=rho, sub=sub, rho_psi=rho_psi)

    def sample_scores(self, batch: Batch, scores: Scores) -> tuple[np.ndarray, np.ndarray]:
        """Each sample's cost and robustness ``(N,)``: its rollout's, or with ``risk.draws``
        ``D > 1`` the mean cost and the ``risk.quantile`` of the robustness of its ``D``
        rollouts (``pi2.risk_scores``).
        """
        n = batch.n_samples
        return risk_scores(scores.C[:n], scores.rho[:n], batch.draws, self.config.risk_quantile)

    def objective(self, batch: Batch, scores: Scores) -> np.ndarray:
        """``J = C + P^lam(rho)`` of the batch's samples, ``(N,)`` (``sample_scores``)."""
        C, rho = self.sample_scores(batch, scores)
        return C + penalty(rho, self.scenario.rho_min, batch.lam)

    def mean_entry(self, batch: Batch, scores: Scores) -> tuple[float, float, list]:
        """Cost, robustness and subtask robustness of the mean policy's rows (after the
        samples'): its one rollout's, or over its fixed draws the mean cost and the
        ``risk.quantile`` of the robustness (of each subtask's too).
        """
        n = batch.n_samples
        if batch.size - n == 1:
            return float(scores.C[-1]), float(scores.rho[-1]), scores.sub[-1].tolist()
        q = self.config.risk_quantile
        return (float(np.mean(scores.C[n:])), float(np.quantile(scores.rho[n:], q)),
                np.quantile(scores.sub[n:], q, axis=0).tolist())

    @property
    def per_robot(self) -> bool:
        """Whether each robot's block is updated with its own weights (``weighting``)."""
        return self.config.weighting == "per_robot"

    def _weigh_robots(self, J_r: np.ndarray) -> np.ndarray:
        """``weighting: per_robot``: the weights ``(R, N)`` of each robot's local objective
        ``J_r (R, N)`` (``credit.local_objective``); ``last_h`` keeps each robot's
        temperature ``(R,)``.

        One robot: the weights of ``J_0`` as the global weighting computes them (the same
        bits). More: every robot's column at once, as the per-step weights are computed
        (``adapt.sample_weights``: the same normalisation, temperature and NaN rule per
        column), one vectorised ESS solve for all robots instead of ``R``.
        """
        if J_r.shape[0] == 1:
            w = self.pi2.weigh(J_r[0])[None]
        else:
            w = np.ascontiguousarray(self.pi2.weigh(np.ascontiguousarray(J_r.T)).T)
        h = self.pi2.last_h if self.config.temperature == "ess" else self.config.h
        self.pi2.last_h = np.broadcast_to(np.asarray(h, dtype=float), (J_r.shape[0],)).copy()
        return w

    def restart_now(self, lam: float) -> bool:
        """Adaptive restart: the mean's objective (scored with ``lam``) rose at the last entry."""
        if not (self.config.nesterov and self.config.nesterov_restart and len(self.history) > 1):
            return False
        rho_min = self.scenario.rho_min
        j = lambda h: h["cost"] + float(penalty(h["robustness"], rho_min, lam))  # noqa: E731
        return j(self.history[-1]) > j(self.history[-2])

    def tell(self, batch: Batch, x: np.ndarray, u: np.ndarray) -> dict:
        """Take the simulated ``x (B, T+1, n)`` and ``u (B, T, m)`` of ``batch``.

        Scores the batch, completes the history entry of its mean row (that of
        ``theta^(k-1)``, returned), and for a batch of samples computes the weights and the
        restart decision (``self.update``) and, with ``learning: central``, updates the PI^2
        state; with ``learning: robots`` the robots apply ``self.update`` themselves.
        """
        if batch.index != self.next_index:
            raise ValueError(f"told batch {batch.index}, expected batch {self.next_index}")
        s = self.scenario
        B = batch.size
        if x.shape != (B, s.T + 1, s.n) or u.shape != (B, s.T, s.m):
            raise ValueError(f"batch {batch.index}: got x {x.shape} and u {u.shape}")
        sc = self.score(x, u)
        cost, rho_mean, sub_mean = self.mean_entry(batch, sc)
        entry = {"iteration": batch.index - 1, "cost": cost, "robustness": rho_mean,
                 "subtask_robustness": sub_mean}
        entry.update(self._pending or {"lam": 0.0})
        entry["wall_s"] = time.perf_counter() - self._t0
        self.history.append(entry)
        first_mean = batch.n_samples           # the mean's first row (its only one, nominal)
        self.trajectory = (x[first_mean].copy(), u[first_mean].copy())
        #: theta of the latest history entry (the mean row of this batch)
        self.entry_theta = (batch.theta[-1] if batch.theta is not None else self.pi2.theta).copy()
        #: the scenario this batch ran with (funnel_adapt swaps ``self.scenario`` below)
        self.entry_scenario = s
        self._pending = None
        self.entry_samples = self.last_samples
        self.last_samples = None
        self.update = None

        if batch.n_samples:
            N, D = batch.n_samples // batch.draws, batch.draws
            J = self.objective(batch, sc)
            restart = self.restart_now(batch.lam)
            if self.config.weighting is Weighting.PER_STEP:
                w = self.pi2.weigh(step_objective(s, x[:N], u[:N], batch.lam,
                                                  rho_psi=sc.rho_psi[:N]))
            elif self.config.weighting is Weighting.PER_ROBOT:
                w = self._weigh_robots(local_objective(s, x[:N], u[:N], sc.sub[:N],
                                                       sc.rho_psi[:N], batch.lam))
            else:
                w = self.pi2.weigh(J)
            self.update = Update(batch=batch.index, w=w, restart=restart, lam=float(batch.lam))
            samples = None if batch.theta is None else (
                batch.theta[:N] if D == 1 else batch.theta[:N * D:D])
            self.pi2.tell_weights(samples, w, restart=restart)
            self.last_samples = (x[:N * D], u[:N * D])
            C, rho = self.sample_scores(batch, sc)
            self._pending = {
                "lam": float(batch.lam),
                "J_mean": float(np.mean(J)), "J_min": float(np.min(J)), "J_max": float(np.max(J)),
                "C_mean": float(np.mean(C)), "C_std": float(np.std(C)),
                "rho_mean": float(np.mean(rho)), "rho_std": float(np.std(rho)),
                "satisfied_frac": float(np.mean(rho >= s.rho_min)),
                "w_max": float(np.max(w)),
                # per robot (R, N): each robot's ESS; per step (N, T) or (N,): over the samples
                "ess": float(np.mean(1.0 / np.sum(w * w, axis=-1 if self.per_robot else 0))),
                "restart": bool(restart),
            }
            if self.config.temperature is Temperature.ESS:
                self._pending["h"] = float(np.mean(self.pi2.last_h))
            if self.adaptation.active:
                self.scenario = self.adaptation.after_iteration(
                    self.pi2, s, lam=batch.lam, rho_mean=rho_mean,
                    sub_rho_mean=np.asarray(sub_mean))
                self._pending.update(self.adaptation.state())
        self.next_index += 1
        return entry

    def state(self, *, keep_samples: bool = False) -> tuple[dict, dict]:
        """Everything the rest of the run depends on, between two batches, as
        ``(scalars, arrays)``: JSON-able scalars and copies of arrays (``checkpoint`` writes
        them after every batch, ``restore`` puts them back).

        Scalars: the next batch index, the history, the sample statistics awaiting the next
        mean's rollout, the wall time so far, the PI^2 state (``PI2.state``: generator states,
        Nesterov ``alpha``, counts, schedule), the adaptation state and the latest ``Update``
        (``learning: robots`` sends it with the next batch). Arrays: PI^2's (``pi2.*``), the
        latest entry's ``theta`` and trajectory, and with ``keep_samples`` the states of the
        latest batch's samples (the sample cloud of the next history entry's episode).
        """
        pi2_scalars, pi2_arrays = self.pi2.state()
        up = self.update
        scalars = {"next_index": self.next_index, "history": copy.deepcopy(self.history),
                   "pending": copy.deepcopy(self._pending),
                   "wall_s": self.history[-1]["wall_s"] if self.history else 0.0,
                   "pi2": pi2_scalars, "adaptation": self.adaptation.state(),
                   "update": None if up is None else {"batch": up.batch, "restart": up.restart,
                                                      "lam": up.lam}}
        arrays = {f"pi2.{k}": v for k, v in pi2_arrays.items()}
        arrays["entry_theta"] = self.entry_theta.copy()
        if up is not None:
            arrays["update.w"] = np.array(up.w)
        if self.trajectory is not None:
            arrays["trajectory.x"], arrays["trajectory.u"] = (a.copy() for a in self.trajectory)
        if keep_samples and self.last_samples is not None:
            arrays["samples.x"] = np.array(self.last_samples[0])
        return scalars, arrays

    def restore(self, scalars: dict, arrays: dict) -> None:
        """Continue from a ``state()``: the next ``ask`` returns the batch the saved run would
        have asked for, and the run ends with the same bits. ``last_samples`` holds only the
        states of the samples (``u`` is None) when they were kept, else it is None. Call it
        on a fresh ``Trainer`` of the same scenario and settings.
        """
        self.next_index = int(scalars["next_index"])
        self.history = copy.deepcopy(scalars["history"])
        self._pending = copy.deepcopy(scalars["pending"])
        self._t0 = time.perf_counter() - float(scalars["wall_s"])
        self.pi2.restore(scalars["pi2"], {k[4:]: v for k, v in arrays.items()
                                          if k.startswith("pi2.")})
        self.scenario = self.adaptation.restore(self.entry_scenario, scalars["adaptation"])
        up = scalars["update"]
        self.update = None if up is None else Update(
            batch=int(up["batch"]), w=np.array(arrays["update.w"]), restart=bool(up["restart"]),
            lam=float(up["lam"]))
        self.entry_theta = np.array(arrays["entry_theta"])
        self.trajectory = ((np.array(arrays["trajectory.x"]), np.array(arrays["trajectory.u"]))
                           if "trajectory.x" in arrays else None)
        self.last_samples = ((np.array(arrays["samples.x"]), None) if "samples.x" in arrays
                             else None)
        self.entry_samples = None

    def result(self) -> TrainResult:
        """The result once ``done``."""
        if not self.done:
            raise RuntimeError("training has not finished")
        last = self.history[-1]
        final = {"cost": last["cost"], "robustness": last["robustness"],
                 "subtask_robustness": last["subtask_robustness"]}
        return TrainResult(self.scenario, self.law.kind, self.seed, self.pi2.theta.copy(),
                           self.history, self.trajectory, final, pi2_config=self.config)


class RolloutBuffers:
    """A ring of ``size`` pairs of rollout outputs ``x (B, T+1, n)``, ``u (B, T, n)``.

    ``next(B, T, n)`` hands out the pairs in turn (a new pair where the shape differs), so a
    batch's ``x, u`` stay untouched while the next ``size - 1`` batches run. The ``Trainer``
    looks one batch back (``entry_samples``, the previous batch's samples, recorded with the
    current entry); three pairs leave one batch to spare.
    """

    def __init__(self, size: int = 3):
        self.pairs: list[tuple[np.ndarray, np.ndarray] | None] = [None] * size
        self.i = 0

    def next(self, B: int, T: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        pair = self.pairs[self.i]
        if pair is None or pair[0].shape != (B, T + 1, n):
            pair = (np.empty((B, T + 1, n)), np.empty((B, T, n)))
            self.pairs[self.i] = pair
        self.i = (self.i + 1) % len(self.pairs)
        return pair


def run(trainer: Trainer, callback=None, *, timings: dict | None = None,
        prefetch: bool = False) -> TrainResult:
    """Drive a ``Trainer`` to the end with the one-process compiled rollout.

    ``callback(trainer, batch, x, u, entry)`` runs after each batch (progress, recording).
    ``x`` and ``u`` live in a ring of three buffers (``RolloutBuffers``): they are overwritten
    two batches later, so a callback that keeps them copies them. ``timings``, a dict, receives
    the seconds spent in each phase summed over the batches (``ask``, ``rollout``, ``tell``,
    ``callback``), for the benchmarks. ``prefetch`` draws each iteration's normals during the
    previous rollouts (``PI2.prefetch``; the same numbers): off by default, as on two cores the
    draw only takes its time from the rollouts (docs/performance.md).
    """
    clock = time.perf_counter
    spent = {"ask": 0.0, "rollout": 0.0, "tell": 0.0, "callback": 0.0}
    buffers = RolloutBuffers()
    trainer.pi2.prefetch(prefetch)
    try:
        with single_threaded_blas():
            while not trainer.done:
                t0 = clock()
                batch = trainer.ask()
                t1 = clock()
                s = trainer.scenario                 # funnel_adapt may swap it between batches
                x0, noise = trainer.draws_of(batch)
                x, u = s.model.rollout(batch.theta, noise, trainer.law.code, trainer.law.gain,
                                       cumulative=True, out=buffers.next(batch.size, s.T, s.n),
                                       x0=x0, latency=trainer.latency)
                t2 = clock()
                entry = trainer.tell(batch, x, u)
                t3 = clock()
                if callback is not None:
                    callback(trainer, batch, x, u, entry)
                spent["ask"] += t1 - t0
                spent["rollout"] += t2 - t1
                spent["tell"] += t3 - t2
                spent["callback"] += clock() - t3
    finally:
        trainer.pi2.prefetch(False)
        if timings is not None:
            timings.update(spent)
    return trainer.result()


def train(scenario: Scenario, *, base_law=None, seed: int = 0, callback=None,
          **pi2_overrides) -> TrainResult:
    """Learn the feedforward ``theta`` of a scenario with PPC- (or LIN-) guided PI^2.

    Parameters
    ----------
    scenario : Scenario
    base_law : {'ppc', 'lin', 'none'} or None
        None uses the scenario's.
    seed : int
    callback : callable, optional
        ``callback(trainer, batch, x, u, entry)`` after each batch (progress, recording);
        ``x`` and ``u`` are overwritten two batches later (see ``run``).
    **pi2_overrides
        E.g. ``iterations=2, samples=8``; the names of ``PI2Config`` fields and CLI flags.

    Returns
    -------
    TrainResult
    """
    return run(Trainer(scenario, base_law=base_law, seed=seed, **pi2_overrides), callback)


def evaluate(scenario: Scenario, theta: np.ndarray, *, base_law=None, runs: int = 30,
             seed: int = 0, trajectories: bool = False, conditions=None, judge=None) -> dict:
    """Run a learned policy ``runs`` times with the scenario's noise (or under deployment
    ``conditions``, a ``core.conditions.Conditions``); mean and std of C and rho, shares,
    quantiles and the runs infeasible at start (``deployment.evaluate``).

    With ``trajectories=True`` the result also holds the states ``"x"``, ``(runs, T+1, n)``;
    ``judge``, a scenario of the same task, scores the runs (its cost and ``rho_min``).
    """
    return deployment.evaluate(scenario, theta, base_law=base_law, runs=runs, seed=seed,
                               trajectories=trajectories, conditions=conditions, judge=judge)
