"""Online replanning: receding-horizon PI^2 of the remaining feedforward from the measured state.

Offline training finds one feedforward ``k_t`` for one start state and one set of conditions.
``Replanner`` re-optimises what is left of it while the policy runs (the online form of
path-integral control, as MPPI, but scored on the STL robustness of the whole trace). One cycle,
at step ``k`` (every ``replan_period`` seconds):

1. **The trace so far.** The observed states ``x_0..x_j`` (``j <= k``, the latest pose's step)
   and the commands ``u_0..u_{k-1}`` the controllers sent.
2. **Latency compensation.** The plan takes effect at step ``s = k + a`` (``a`` =
   ``replan_delay / dt`` rounded up, at least 1: the time a cycle takes to compute and deliver).
   ``x_{j+1}..x_k`` are predicted by integrating the commands already sent from the latest pose
   (``Model.integrate``, no noise); the steps ``k..s-1``, whose commands are not yet sent, run
   the current plan through the model (with the controllers' latency ``d``: the command of
   step ``t`` sees ``x_{t-d}``, from the trace where ``t - d < k``). Every sample rolls out from
   step ``k``, with the current plan in its rows ``k..s-1`` (identical in every sample) and
   its own feedforward from ``s``.
3. **PI^2 over the remaining horizon.** ``replan_iterations`` iterations of
   ``replan_samples`` rollouts (``core.pi2.PI2``, ``core.rollout.Model.from_step``), warm-
   started from the current plan shifted: the samples are
   ``k~_t = k_t^plan + sum_{s <= t' <= t} dtheta~_t'``, ``t = s..T-1``, with the increments
   ``dtheta~`` drawn as training draws ``theta`` (per-step covariance ``replan_cov I``; with
   ``learning: robots`` one ``(2, 2)`` block per robot, each from its own stream, as in
   training), so ``dtheta = 0`` is the current plan itself.
4. **The score**, the training's cost and constraint: ``J = C(tau) + sum_i P^lam(rho_i(tau))``
   of the whole trace ``tau`` = the past followed by the predicted future, with the scenario's
   cost and ``P^lam`` the cubic penalty below ``rho_min + replan_margin`` of each subtask's
   robustness ``rho_i`` (``rho = min_i rho_i``: the same constraint as training's
   ``P^lam(rho)``, but a violation already in the past, which no plan can undo, leaves the
   other subtasks' constraints in force). ``rho(tau)`` is ``Task.robustness`` of the
   concatenated trace (the test checks it). The penalty forgives the past (``forgive``): a
   dip below ``rho_min + delta`` before the plan's first step, at a sample the subtask's
   robustness is capped by (``Task.always``: a ``G`` window, the samples every inner window of
   an ``F G`` shares), is raised to ``rho_min + delta`` there, so that it caps no candidate
   and the penalty still measures the future. Without it one noisy dip froze a subtask's
   penalty for the rest of the run, and the cycles, free to spend nothing on that subtask,
   let it sink to the dip while the noise made new ones (docs/replanning.md).
5. **Hand on** the best plan seen: a candidate (every sample and mean of the cycle) replaces
   the incumbent, the current plan, only if it is better under that score and not less robust
   (``better``: a lower ``J`` and a predicted robustness at least the incumbent's). A plan
   already optimal is not made worse, and robustness is never traded for cost.

Before the start (``first_step=0``) one longer cycle plans from the measured start: a broad
search (``replan_initial_iterations`` at ``replan_initial_cov``), then its refinement
(``replan_refine_iterations``) from the best plan found, the covariance halved after every
iteration that finds nothing better. A plan the conditions break needs the broad steps; one
that still meets ``rho_min`` among many constraints is improved only by far smaller ones
(docs/replanning.md, "The refinement of the pre-start cycle").

Randomness: cycle ``c`` of run ``r`` draws from ``streams.replan_rng(seed, c, run=r)`` (one
stream per robot block with ``learning: robots``), so a cycle is reproducible alone.

What a per-robot replanner would need (docs/replanning.md): the robots' blocks are already
separable given the sample weights (``decentral``), so each robot could draw its own block and
apply the update; it would still need every robot's sampled feedforward (or its rollout) to
score a joint sample, i.e. either the whole batch ``(N, T - s, m)`` on every robot each cycle
or one scorer that broadcasts the ``N`` weights back, as the decentralised training does.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..core.decentral import robot_columns
from ..core.pi2 import PI2, penalty
from ..core.stl import Task
from ..core.streams import replan_rng
from ..errors import ConfigError, ShapeError
from ..kernels.prefix import base_plus_cumsum


#: The default margin ``delta = MARGIN_FACTOR * rho_min``: measured (docs/replanning.md) on the
#: three robots under 50 ms latency and 0.2 m/s noise. There the failures are dips of the pair
#: distance while the constraint is active for seconds (the consensus drift pulls the pair
#: together, and the cheapest plan rides the margin), by the noise of one cycle: 1.5 rho_min
#: left 86.7-93.3 % of the runs above rho_min on seeds 2, 5 and 7 (runs 0-59), 2 rho_min
#: 96.7-98.3 % at a mean C 0.3-1.3 % lower (fewer late corrections).
MARGIN_FACTOR = 2.0

#: The default ``replan_delay`` (s) in virtual time (``stl-pi2 evaluate --replan``, lockstep),
#: where a plan arrives exactly when it is due, and in real time, where it must cover the
#: cycle's wall time: 50-90 ms on two cores beside the deployment (docs/replanning.md; with
#: 0.05 s most real-time plans came late). In virtual time a shorter delay plans from fresher
#: poses, and 0.1 s there met rho_min less often (docs/replanning.md compares the two).
DELAY_VIRTUAL = 0.05
DELAY_REAL_TIME = 0.1

#: The default ``replan_initial_cov`` of the pre-start cycle, ``INITIAL_COV_FACTOR *
#: pi2.cov_init``: measured (docs/replanning.md) on the three robots under 50 ms latency and
#: 0.2 m/s noise (seed 8, 30 runs) a tenth (the cycles' covariance) left 56.7 % of runs above
#: rho_min at C 9.18, a third 86.7 % at C 9.23, cov_init itself 83.3 % at C 9.48; on a squad
#: (seed 0, 20 runs) a third 95 %, cov_init 90 %.
INITIAL_COV_FACTOR = 1.0 / 3.0

#: The refinement's covariance factor: after the pre-start cycle's broad search, its
#: refinement (``replan_refine_iterations``) scales the covariance by this after every
#: iteration that finds nothing better. Measured (docs/replanning.md) on the pre-start plans
#: of four policies under 50 ms latency: 0.5 over 100 iterations lowered J on every one
#: (a 12-robot ring 39.4 -> 6.1, where the broad search found nothing), 0.7 less so.
REFINE_SHRINK = 0.5

#: The default real-time budget of a cycle, ``BUDGET_FACTOR * replan_delay``: the plan is due
#: at its first step, ``replan_delay`` after the poses; the rest is for the final rollout, the
#: message and the controllers (measured in docs/replanning.md: a cycle's plan arrives
#: 3-10 ms after it is handed on).
BUDGET_FACTOR = 0.8


@dataclass(frozen=True)
class ReplanSettings:
    """The replanner's parameters; checked on construction (one line naming the key).

    Parameters
    ----------
    replan_period : float
        Seconds between cycles (> 0); rounded to whole steps, at least one.
    replan_iterations : int
        PI^2 iterations per cycle (>= 1).
    replan_samples : int
        Rollouts per iteration (>= 2).
    replan_delay : float or None
        Seconds from the poses a cycle starts from to the step its plan takes effect at
        (>= 0; rounded up to whole steps, at least one). None (the default): ``DELAY_VIRTUAL``
        (0.05 s) in virtual time, ``DELAY_REAL_TIME`` (0.1 s) in real time.
    replan_cov : float or None
        Per-step covariance ``c I`` of the sampled increments (> 0); None: a tenth of the
        scenario's ``pi2.cov_init`` (training's first exploration explores the whole plan; a
        cycle refines one that is nearly right).
    replan_margin : float or None
        ``delta >= 0``: the replanner's constraint is ``rho >= rho_min + delta`` (headroom for
        the noise until the next cycle); 0 is the training's constraint. None (the default):
        ``MARGIN_FACTOR * rho_min``, the scale of the task's own requirement (``margin``).
    replan_lam : float or None
        Penalty weight (> 0); None: ``100 pi2.lam_end``, a hundred times the training's last
        (the same constraint, held harder: a cycle has a few iterations to meet it, not the
        whole schedule).
    replan_initial_iterations : int
        Iterations of the cycle run before the start (``first_step=0``), while the robots wait
        for their first plan (>= 1): the plan of the measured start, which no later cycle can
        correct for the steps before it takes effect.
    replan_initial_cov : float or None
        Per-step covariance of that cycle's samples (> 0); None: ``INITIAL_COV_FACTOR``
        (a third) of the scenario's ``pi2.cov_init``, more than the cycles' tenth: it is a short
        training of the whole plan (100 iterations, not 3), the one chance to reshape the first
        steps, where a learned plan that sits at ``rho_min`` dips first.
    replan_refine_iterations : int
        Iterations of the pre-start cycle's refinement (>= 0; 0: none): after the broad
        search, PI^2 from its best plan at ``replan_initial_cov`` again, the covariance halved
        (``REFINE_SHRINK``) after every iteration that finds nothing better. A learned plan that
        already meets ``rho_min`` sits near its optimum among many constraints, where only steps
        far smaller than those that reshape a failing plan improve it (on a 12-robot ring no
        sample of the broad search did); the halving finds that scale, and a plan the broad
        search reshaped is polished. The broad search keeps its bits (the refinement draws after
        it, from the same streams).
    replan_budget : float or None
        Real time only: seconds of the clock a cycle may spend on its iterations (> 0),
        counted from the time of its scheduled step (a cycle that starts late has less). The
        cycle starts no iteration that would end after them (judged by the mean of its
        iterations so far) and hands on the best plan so far (at least one iteration always
        runs): a loaded machine gets fewer iterations, not a late plan. None (the default):
        ``BUDGET_FACTOR * replan_delay``, the rest of the delay for the last rollout and the
        delivery. Lockstep and
        ``stl-pi2 evaluate --replan`` run in virtual time and always run every iteration (the
        same plans whatever the machine).
    """

    replan_period: float = 0.2
    replan_iterations: int = 3
    replan_samples: int = 50
    replan_delay: float | None = None
    replan_cov: float | None = None
    replan_margin: float | None = None
    replan_lam: float | None = None
    replan_initial_iterations: int = 100
    replan_initial_cov: float | None = None
    replan_refine_iterations: int = 100
    replan_budget: float | None = None

    def __post_init__(self):
        def real(v):
            return (isinstance(v, (int, float, np.integer, np.floating))
                    and not isinstance(v, bool) and math.isfinite(v))

        def integer(v):
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

        checks = [
            ("replan_period", real(self.replan_period) and self.replan_period > 0,
             "a finite number of seconds > 0"),
            ("replan_iterations", integer(self.replan_iterations) and self.replan_iterations >= 1,
             "an integer >= 1"),
            ("replan_samples", integer(self.replan_samples) and self.replan_samples >= 2,
             "an integer >= 2"),
            ("replan_initial_iterations", integer(self.replan_initial_iterations)
             and self.replan_initial_iterations >= 1, "an integer >= 1"),
            ("replan_refine_iterations", integer(self.replan_refine_iterations)
             and self.replan_refine_iterations >= 0, "an integer >= 0 (0: no refinement)"),
            ("replan_delay", self.replan_delay is None or (real(self.replan_delay)
                                                           and self.replan_delay >= 0),
             "a finite number of seconds >= 0 (or null: 0.05 s in virtual time, 0.1 s in "
             "real time)"),
            ("replan_cov", self.replan_cov is None or (real(self.replan_cov)
                                                       and self.replan_cov > 0),
             "a finite number > 0 (or null: pi2.cov_init / 10)"),
            ("replan_initial_cov", self.replan_initial_cov is None or (
                real(self.replan_initial_cov) and self.replan_initial_cov > 0),
             "a finite number > 0 (or null: pi2.cov_init / 3)"),
            ("replan_margin", self.replan_margin is None or (
                real(self.replan_margin) and self.replan_margin >= 0),
             f"a finite number >= 0 (or null: {MARGIN_FACTOR:g} rho_min)"),
            ("replan_lam", self.replan_lam is None or (real(self.replan_lam)
                                                       and self.replan_lam > 0),
             "a finite number > 0 (or null: 100 pi2.lam_end)"),
            ("replan_budget", self.replan_budget is None or (real(self.replan_budget)
                                                             and self.replan_budget > 0),
             "a finite number of seconds > 0 (or null: 0.8 replan_delay)"),
        ]
        for key, ok, expected in checks:
            if not ok:
                raise ConfigError(f"{key} = {getattr(self, key)!r}: expected {expected}")

    def margin(self, rho_min: float) -> float:
        """``delta``: ``replan_margin``, or ``MARGIN_FACTOR * rho_min`` when it is None."""
        if self.replan_margin is None:
            return MARGIN_FACTOR * max(float(rho_min), 0.0)
        return float(self.replan_margin)

    def budget(self, dt: float) -> float:
        """Return a real-time cycle's seconds for its iterations.

        ``replan_budget`` or, when None, ``BUDGET_FACTOR`` times the real-time delay ``a dt``
        (``delay_steps(dt, real_time=True)``).
        """
        if self.replan_budget is None:
            return BUDGET_FACTOR * self.delay_steps(dt, real_time=True) * dt
        return float(self.replan_budget)

    def period_steps(self, dt: float) -> int:
        """Steps between cycles: ``replan_period / dt`` rounded, at least 1."""
        return max(1, int(round(self.replan_period / dt)))

    def delay_steps(self, dt: float, real_time: bool = False) -> int:
        """``a``: ``replan_delay / dt`` rounded up (to 1e-9), at least 1.

        ``replan_delay`` None: ``DELAY_REAL_TIME`` with ``real_time``, else ``DELAY_VIRTUAL``.
        """
        delay = self.replan_delay
        if delay is None:
            delay = DELAY_REAL_TIME if real_time else DELAY_VIRTUAL
        return max(1, int(math.ceil(delay / dt - 1e-9)))


@dataclass
class Plan:
    """A feedforward for the steps ``first_step..T-1``.

    Attributes
    ----------
    plan_id : int
        Increasing per replanner (0 is the learned plan).
    first_step : int
        The step its first row applies to.
    kff : (T - first_step, m) array
        ``k_t`` for ``t = first_step..T-1``.
    pose_step : int
        The step of the latest pose it was planned from (-1 for the learned plan).
    stamp_ns : int
        When its poses were taken (ns on the node's clock; the plan latency counts from it).
    predicted : dict
        ``J``, ``cost``, ``robustness`` of the predicted whole trace, ``improved`` (whether a
        candidate replaced the incumbent) and the incumbent's ``J0``, ``robustness0``.
    """

    plan_id: int
    first_step: int
    kff: np.ndarray
    pose_step: int = -1
    stamp_ns: int = 0
    predicted: dict = field(default_factory=dict)

    def __post_init__(self):
        self.kff = np.asarray(self.kff, dtype=float)
        if self.kff.ndim != 2 or self.first_step < 0:
            raise ShapeError(f"plan {self.plan_id}: kff must be (T - first_step, m) with "
                             f"first_step >= 0, got {self.kff.shape} from {self.first_step}")

    @property
    def last_step(self) -> int:
        """One past the last step it covers (``T``)."""
        return self.first_step + self.kff.shape[0]


def better(J_a: float, rho_a: float, J_b: float, rho_b: float) -> bool:
    """Whether candidate ``a`` replaces ``b``: a lower ``J`` and a robustness not lower.

    ``J_a < J_b and rho_a >= rho_b``: the score decides, but predicted robustness is never
    traded for cost (without noise the predictions come true, so the deployed robustness never
    falls below the learned plan's). A non-finite candidate never replaces anything.
    """
    if not (math.isfinite(J_a) and math.isfinite(rho_a)):
        return False
    if not (math.isfinite(J_b) and math.isfinite(rho_b)):
        return True
    return J_a < J_b and rho_a >= rho_b


def past_dips(task, rho_psi: np.ndarray, fixed: int, rho_req: float) -> tuple[int, ...]:
    """The subtasks ``forgive`` has work for, from one trace's ``rho_psi (T + 1, M)``.

    Those whose ``rho^psi`` is below ``rho_req`` at a sample up to ``fixed`` that caps them
    (``Task.always``).
    """
    dips = []
    for i, (first, last) in enumerate(task.always):
        last = min(int(last), fixed)
        if first <= last and rho_psi[first:last + 1, i].min() < rho_req:
            dips.append(i)
    return tuple(dips)


def forgive(task, rho_psi: np.ndarray, sub: np.ndarray, fixed: int,
            rho_req: float) -> np.ndarray:
    """Each subtask's robustness with the dips no plan can undo raised to ``rho_req``.

    ``rho_psi (B, T + 1, M)`` and ``sub (B, M)`` of ``B`` traces that share their states up to
    ``fixed``. At a sample ``t <= fixed`` that subtask ``i``'s robustness takes the minimum
    over (``Task.always``), ``rho^psi_i(t) < rho_req`` caps ``rho_i`` of every candidate
    alike: its penalty would be the same for all of them, and the candidates would differ only
    in cost, free to let that subtask sink to the dip while the noise makes new ones. Raised to
    ``rho_req`` there, the penalty measures what the candidates can still change. Samples a
    maximum reads (``F``) keep their values: a goal not reached in the past is still to be
    reached. Nothing to raise: ``sub`` itself (the same bits). ``rho_psi`` is changed in place.
    """
    dips = past_dips(task, rho_psi[0], fixed, rho_req)     # the traces share those samples
    for i in dips:
        first, last = task.always[i]
        block = rho_psi[:, first:min(int(last), fixed) + 1, i]
        np.maximum(block, rho_req, out=block)
    return task.subtask_robustness(rho_psi=rho_psi) if dips else sub


class Replanner:
    """Receding-horizon PI^2 of one deployment (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    law : BaseLaw
        The base law the policy was trained with.
    kff : (T, m) array
        The learned feedforward ``k_t`` (``DeployedRun.kff``): plan 0.
    settings : ReplanSettings
    seed : int
    run : int
        Index of the deployment run (its own random streams).
    learning : {'central', 'robots'}
        ``'robots'``: one covariance block (and stream) per robot, as in training.
    latency_steps : int
        ``d``: the controllers' command of step ``t`` sees the state of step ``max(t - d, 0)``
        (``core.conditions``); the predictions run the model with that latency.
    real_time : bool
        The cycles run on a real clock (the node outside lockstep): the default delay is then
        ``DELAY_REAL_TIME`` (``ReplanSettings.delay_steps``).
    """

    def __init__(self, scenario, law, kff: np.ndarray, settings: ReplanSettings | None = None,
                 *, seed: int = 0, run: int = 0, learning: str = "central",
                 latency_steps: int = 0, real_time: bool = False):
        s = scenario
        self.scenario = s
        self.law = law
        self.settings = settings or ReplanSettings()
        kff = np.array(kff, dtype=float)
        if kff.shape != (s.T, s.m):
            raise ShapeError(f"kff must be (T, m) = ({s.T}, {s.m}), got {kff.shape}")
        if learning not in ("central", "robots"):
            raise ConfigError(f"learning = {learning!r}: expected 'central' or 'robots'")
        self.learning = learning
        if isinstance(latency_steps, bool) or not isinstance(latency_steps, (int, np.integer)) \
                or latency_steps < 0:
            raise ConfigError(f"latency_steps = {latency_steps!r}: expected an integer >= 0")
        self.latency = int(latency_steps)
        self.seed = int(seed)
        self.run = int(run)
        st = self.settings
        self.period = st.period_steps(s.dt)
        self.real_time = bool(real_time)
        self.delay = st.delay_steps(s.dt, real_time=self.real_time)
        self.lam = float(100.0 * s.pi2.lam_end if st.replan_lam is None else st.replan_lam)
        self.margin = st.margin(s.rho_min)
        self.rho_req = float(s.rho_min + self.margin)
        overrides = dict(iterations=st.replan_iterations, samples=st.replan_samples,
                         cov_init=float(s.pi2.cov_init / 10.0 if st.replan_cov is None
                                        else st.replan_cov),
                         nesterov=False, weighting="trajectory", funnel_adapt="off",
                         lam_schedule="linear", lam_start=self.lam, lam_end=self.lam)
        if learning == "robots":
            overrides["cov_structure"] = "per_robot"
        self.config = s.pi2.with_overrides(**overrides)
        self.initial_cov = float(INITIAL_COV_FACTOR * s.pi2.cov_init
                                 if st.replan_initial_cov is None else st.replan_initial_cov)
        #: the plan in force, as a full-horizon (T, m) array (rows before its first step are
        #: those of earlier plans: what was applied there)
        self.kff = kff
        self.plan = Plan(0, 0, kff.copy())
        self.cycles = 0
        self.improved = 0
        #: cycles that stopped early at their ``deadline`` (``replan_budget``)
        self.cut = 0
        #: the clock of ``deadline`` and of ``timings`` (seconds; injectable for tests)
        self.clock = time.perf_counter
        self._buffers = None
        self._dip_tasks: dict[tuple[int, ...], Task] = {}
        self._flat: dict[str, np.ndarray] = {}
        #: seconds spent per phase, summed over the cycles (``benchmarks/bench_replan.py``)
        self.timings = {"ask": 0.0, "rollout": 0.0, "score": 0.0, "tell": 0.0}

    # ----- the trace ---------------------------------------------------------------------------
    def predict_to(self, x_obs: np.ndarray, u_sent: np.ndarray) -> np.ndarray:
        """States ``x_0..x_k (k + 1, n)``: the observed ones, then the sent commands integrated.

        Parameters
        ----------
        x_obs : (j + 1, n) array
            Observed states of steps ``0..j``.
        u_sent : (k, m) array
            Commands sent for steps ``0..k-1``, ``k >= j``.
        """
        s = self.scenario
        x_obs = np.asarray(x_obs, dtype=float)
        u_sent = np.asarray(u_sent, dtype=float).reshape(-1, s.m)
        j, k = x_obs.shape[0] - 1, u_sent.shape[0]
        if x_obs.ndim != 2 or x_obs.shape[1] != s.n or j < 0 or k < j:
            raise ShapeError(f"x_obs must be (j + 1, {s.n}) and u_sent (k, {s.m}) with k >= j; "
                             f"got {x_obs.shape} and {u_sent.shape}")
        x = np.empty((k + 1, s.n))
        x[:j + 1] = x_obs
        for t in range(j, k):
            x[t + 1] = s.model.integrate(x[t][None], u_sent[t][None], None)[0]
        return x

    def score(self, x_past: np.ndarray, u_past: np.ndarray, xs: np.ndarray,
              us: np.ndarray, fixed: int | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(J, C, rho)`` of the past ``x_0..x_k``, ``u_0..u_{k-1}`` followed by each rollout.

        ``xs (B, T - k + 1, n)`` starts with ``x_k`` (its first row is the past's last); ``us``
        is ``(B, T - k, m)``. The traces are concatenated and scored as training scores its
        rollouts: ``Task.evaluate``, the scenario's cost, the cubic penalty. ``fixed``: the
        last state no candidate changes (the plan's first step; None: ``k``). A dip below
        ``rho_min + delta`` at or before it, at a sample the subtask's robustness takes the
        minimum over (``Task.always``), is forgiven in the penalty (``forgive``); ``rho`` is
        the trace's own robustness.
        """
        s = self.scenario
        k = x_past.shape[0] - 1
        B = xs.shape[0]
        # the traces live in buffers kept between calls (a fresh (B, T+1, n) array costs the
        # first touch of its pages, more than the copy); the past is written once per cycle
        buf = self._buffers
        if buf is None or buf[0].shape[0] < B:
            buf = self._buffers = (np.empty((B, s.T + 1, s.n)), np.empty((B, s.T, s.m)),
                                   [None])
        xb, ub, past_of = buf
        if past_of[0] is not x_past:
            xb[:, :k] = x_past[:k]
            ub[:, :k] = u_past[:k]
            past_of[0] = x_past
        x, u = xb[:B], ub[:B]
        x[:, k:] = xs
        u[:, k:] = us
        fixed = k if fixed is None else int(fixed)
        # the states up to ``fixed`` are every trace's: one trace says which subtasks dip there
        # (0.1 ms); the batch's per-time robustness only where the cost reads it (it costs a
        # fifth of the score's time), and that of the subtasks to forgive alone
        dips = past_dips(s.task, s.task.evaluate(x[0])[0], fixed, self.rho_req)
        rho_psi, sub, rho = s.task.evaluate(x, psi=s.cost_reads_psi)
        C = s.cost(x, u, rho_psi=rho_psi)
        if dips:
            sub = self._forgiven(x, sub, dips, fixed)
        # one penalty per subtask: a violation already in the past (which no plan can undo)
        # leaves the others' constraints in force, which the penalty of the minimum would not
        return C + np.sum(penalty(sub, self.rho_req, self.lam), axis=-1), C, rho

    def _forgiven(self, x: np.ndarray, sub: np.ndarray, dips: tuple[int, ...],
                  fixed: int) -> np.ndarray:
        """``sub (B, M)`` with the subtasks ``dips`` forgiven (``forgive``) on the traces ``x``.

        ``forgive`` runs on a task of those subtasks alone (kept per set), whose per-time
        robustness costs a fraction of the whole task's; the other columns are ``sub``'s.
        """
        small = self._dip_tasks.get(dips)
        if small is None:
            t = self.scenario.task
            small = self._dip_tasks[dips] = Task(tuple(t.subtasks[i] for i in dips), t.dt, t.T,
                                                 t.n_robots)
        rho_psi, part, _ = small.evaluate(x)
        out = sub.copy()
        out[:, list(dips)] = forgive(small, rho_psi, part, fixed, self.rho_req)
        return out

    # ----- one cycle ---------------------------------------------------------------------------
    def warm_up(self) -> None:
        """Load the kernels a cycle from a step ``k > 0`` needs that the pre-start cycle did not.

        Such a cycle writes its candidates after the plan's first rows (a non-contiguous
        ``base_plus_cumsum`` target) and, once the past dips, re-scores the forgiven subtasks
        from their per-time robustness (``Task.subtask_robustness``, one trace and a batch).
        Each loaded its kernel from numba's cache inside the first cycle after the start: 22 ms
        on a quiet machine, and on a loaded one that cycle's plan came 28-191 ms after its
        first step in every run (docs/replanning.md, "Real time"). Nothing else happens: no
        stream is drawn, no plan made, no count changes. ``ReplanLoop`` calls it after the
        pre-start cycle, while the robots wait.
        """
        s = self.scenario
        N, m = self.config.samples, s.m
        rows = np.zeros((N + 1, 3, m))
        base_plus_cumsum(np.zeros((N, 2, m)), np.zeros((2, m)), rows[:N, 1:])
        base_plus_cumsum(np.zeros((1, 2, m)), np.zeros((2, m)), rows[:1, 1:])
        rho_psi = np.zeros((2, s.T + 1, s.task.M))
        s.task.subtask_robustness(rho_psi=rho_psi)
        s.task.subtask_robustness(rho_psi=rho_psi[0])

    def _work(self, name: str, shape: tuple) -> np.ndarray:
        """A C-contiguous work array of ``shape`` on a flat buffer kept between cycles.

        The horizon only shrinks, so the buffers of the first cycle serve every later one, and
        their pages are touched once (a fresh array of a three-robot batch costs the first touch
        of its pages, a third of the rollout's time).
        """
        size = int(np.prod(shape))
        buf = self._flat.get(name)
        if buf is None or buf.size < size:
            buf = self._flat[name] = np.empty(size)
        return buf[:size].reshape(shape)

    def replan(self, x_obs: np.ndarray, u_sent: np.ndarray, *,
               first_step: int | None = None, deadline: float | None = None) -> Plan | None:
        """One cycle at step ``k = len(u_sent)``; the new plan from ``s = k + a``, or None.

        ``first_step`` overrides ``s`` (``>= k``): ``0`` for the cycle run before the start,
        from the measured start, while the robots wait; in real time, the scheduled ``K + a``
        of a cycle that started late (``ReplanLoop``). None when ``s >= T`` (nothing left to
        plan). ``deadline`` (a time of ``self.clock``): no new iteration starts that would end
        after it, judged by the mean of the cycle's iterations so far (the first always runs;
        ``replan_budget``); the plan's ``predicted["iterations"]`` says how many ran, and
        ``cut`` counts the cycles it shortened. See the module docstring.
        """
        s = self.scenario
        x_past = self.predict_to(x_obs, u_sent)
        k = x_past.shape[0] - 1
        first = k + self.delay if first_step is None else int(first_step)
        if first < k:
            raise ValueError(f"first_step {first} is before the current step {k}")
        if first >= s.T:
            return None
        u_past = np.asarray(u_sent, dtype=float).reshape(-1, s.m)
        model = s.model.from_step(k, x_past[k])
        d = self.latency
        # x_{k-d}..x_{k-1} for the delayed commands of steps k..k+d-1 (x_0 before the start)
        history = x_past[np.clip(np.arange(k - d, k), 0, None)]
        N = self.config.samples
        head = first - k                                  # rows k..s-1: the current plan
        Tr = s.T - first
        config = self.config
        if first == 0:
            config = config.with_overrides(iterations=self.settings.replan_initial_iterations,
                                           cov_init=self.initial_cov)
        if self.learning == "robots":
            rngs = [replan_rng(self.seed, self.cycles, r, self.run) for r in range(s.R)]
            groups = robot_columns(s)
        else:
            rngs, groups = replan_rng(self.seed, self.cycles, run=self.run), None
        rows = self._work("rows", (N + 1, s.T - k, s.m))
        rows[:, :head] = self.kff[k:first]
        out = (self._work("xs", (N + 1, s.T - k + 1, s.n)),
               self._work("us", (N + 1, s.T - k, s.n)))
        clock, spent = self.clock, self.timings

        def search(base, config, best, deadline=None, shrink=1.0):
            """``config.iterations`` of PI^2 around ``base`` (rows s..T-1).

            Returns the best candidate seen, the iterations run, whether the deadline cut
            them, and ``(J, rho)`` of ``base`` itself.

            ``best`` None: ``base`` (the first iteration's mean, ``dtheta = 0``) is the
            incumbent. ``shrink < 1``: the covariance is scaled by it after every iteration
            whose candidates found nothing ``better`` (the refinement).
            """
            pi2 = PI2(np.zeros((Tr, s.m)), config, rngs, groups=groups)
            iterations = config.iterations
            it, cut, began = 0, False, None
            while True:
                last = it == iterations or cut
                t0 = clock()
                if it == 0:
                    began = t0                         # the cycle's first iteration
                if last:                                  # the final mean alone
                    samples, B = None, 1
                    base_plus_cumsum(pi2.theta[None], base, rows[:1, head:])
                else:
                    samples, B = pi2.ask(out=self._work("samples", (N, Tr, s.m))), N + 1
                    # k~ = k_plan + cumsum(dtheta~), in one pass into the batch's rows
                    base_plus_cumsum(samples, base, rows[:N, head:])
                    # the mean row: the base itself in the first iteration (dtheta = 0)
                    if it == 0:
                        rows[N, head:] = base
                    else:
                        base_plus_cumsum(pi2.theta[None], base, rows[N:N + 1, head:])
                t1 = clock()
                xs, us = model.rollout(rows[:B], None, self.law.code, self.law.gain,
                                       latency=d, history=history,
                                       out=(out[0][:B], out[1][:B]))
                t2 = clock()
                J, C, rho = self.score(x_past, u_past, xs, us, fixed=first)
                t3 = clock()
                spent["ask"] += t1 - t0
                spent["rollout"] += t2 - t1
                spent["score"] += t3 - t2
                if it == 0:
                    at_base = (float(J[N]), float(rho[N]))
                    if best is None:
                        best = at_base + (float(C[N]), None)
                gained = False
                for b in range(B):
                    if better(float(J[b]), float(rho[b]), best[0], best[1]):
                        best = (float(J[b]), float(rho[b]), float(C[b]), rows[b, head:].copy())
                        gained = True
                if last:
                    return best, it, cut, at_base
                t4 = clock()
                pi2.tell(samples, J[:N])
                if shrink < 1.0 and not gained:
                    pi2.scale_cov(shrink)
                t5 = clock()
                spent["tell"] += t5 - t4
                it += 1
                # the next iteration would end after the deadline, judged by the mean of
                # this cycle's (they cost alike: the same samples over the same horizon)
                cut = (deadline is not None and it < iterations
                       and t5 + (t5 - began) / it >= deadline)

        best, it, cut, (J0, rho0) = search(self.kff[first:], config, None, deadline)
        if first == 0 and self.settings.replan_refine_iterations:
            # the refinement, from the best plan so far, on the same streams (the broad search
            # keeps its bits): a plan near its optimum among many constraints (a learned plan
            # that meets rho_min) is improved only by steps far smaller than those that
            # reshape one that fails, and the halving finds that scale (docs/replanning.md)
            start = self.kff[first:] if best[3] is None else best[3]
            refine = config.with_overrides(iterations=self.settings.replan_refine_iterations)
            best, more, _, _ = search(start, refine, best, shrink=REFINE_SHRINK)
            it += more
        self.cycles += 1
        self.cut += cut
        improved = best[3] is not None
        if improved:
            self.improved += 1
            self.kff = self.kff.copy()
            self.kff[first:] = best[3]
        self.plan = Plan(self.plan.plan_id + 1, first, self.kff[first:].copy(),
                         pose_step=np.asarray(x_obs).shape[0] - 1,
                         predicted={"J": best[0], "robustness": best[1], "cost": best[2],
                                    "improved": improved, "J0": J0, "robustness0": rho0,
                                    "iterations": it})
        return self.plan
