"""Scenarios as data: YAML files under ``config/`` loaded into validated frozen dataclasses.

A new task needs a new YAML file, never new code. The file's keys (all others are errors)::

    name: consensus                     # identifier used in logs and recordings
    description: "..."                  # optional free text
    dt: 0.01                            # seconds per step
    horizon: 10.0                       # seconds; T = horizon / dt steps, T + 1 samples
    robots: [robot1, robot2, robot3]    # names (ROS namespaces); robot i is p_i in STL strings
    initial_state: [[3.0, 0.8], ...]    # one [x, y] per robot (metres)
    dynamics: {coupling: 0.1, graph: complete}   # f(x) = -c (L kron I2) x; graph: complete |
                                        # none | [[1, 2], [2, 3]] (1-based edges)
    input_bound: 1.0                    # ||u_i|| <= bound, a number or one per robot (m/s)
    process_noise: {std: 0.0}           # velocity noise std (m/s), a number or one per robot
    rho_min: 0.02                       # required robustness
    task:                               # the conjunction of temporal formulas
      - name: phi1                      # optional, distinct; phi<i> (1-based) where not given
        temporal: "F[0,7] G[0,inf]"     # G[a,b] | F[a,b] | F[a,b] G[c,d], seconds, inf allowed
        psi:                            # conjunction of predicates
          - {type: point, robot: 1, op: within, center: [2.0, 4.2], radius: 0.1}
        funnel: {rho_max: 0.1, gamma_0: -4.0, gamma_inf: rho_min, t_c: 7.0}
        transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
        weight: 0.142857                # optional beta_i; default 1/M for every subtask
    cost: {name: energy}                # or {name: time_to_reach, subtask: 1}
    base_law: {type: ppc}               # ppc | lin (with gain: 1.0, K_t = gain I) | none;
                                        # mix: uniform (beta_i = 1/M) | per_robot (§22)
    pi2: {iterations: 50, samples: 100, elite: 80, h: 10.0, cov_init: 2.0e-4,
          cov_min: 2.0e-7, lam: {schedule: log, start: 2.0, end: 10000.0},
          nesterov: true, nesterov_restart: false, cov_center: new}
          # beyond the paper, all off by default (docs/scenarios.md):
          # weighting: trajectory | per_step | per_robot; temperature: fixed | ess, ess_target:
          # 0.2; lam: {schedule: dual, start, step, min, max, margin};
          # funnel_adapt: off | shift, funnel_step: 0.05, funnel_max: 0.5
          # train_under: nominal | deployment; risk: {draws: 1, quantile: 0.05}
    recording: {every: 10}              # which iterations the CLI and learner record
    deployment: {latency: 0.05, noise_std: 0.1, start_offset: 0.02}
                                        # optional: the conditions a policy must hold under
                                        # (core.conditions; seconds, m/s, metres); a missing
                                        # noise_std is process_noise.std, the others 0

Predicate types (robots are 1-based): ``point`` (``robot``, ``op: within|outside``,
``center``, ``radius``), ``pair`` (``robots: [i, j]``, ``op: at_most|at_least``,
``distance``), ``centroid`` (``robot``, ``others: [j, ...]``, ``op: within|outside``,
``radius``), ``halfplane`` (``robot``, ``normal: [a_x, a_y]``, ``offset``: ``a . p >= offset``).
Files are read with YAML 1.2 rules (``yaml12``: ``2e-7`` is a number, ``yes`` a string).
Every number must be finite; a disc's radius must be > 0 (``checks.radius``, the rule the
recorder's ``Disc`` uses). Funnel values may be the string ``rho_min``. If ``t_c`` is left out it
is the outer deadline ``b`` of an eventually-formula and the horizon otherwise (docs/decisions.md
§11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from . import checks
from . import yaml12
from ..core.conditions import Conditions
from ..core.control_laws import BaseLaw
from ..core.costs import COSTS, READS_PSI, make_cost
from ..core.credit import subtask_robots
from ..core.dynamics import drift_matrix
from ..errors import ConfigError, ShapeError
from ..core.funnel import Funnel, Transform
from ..core.pi2 import PI2Config
from ..core.rollout import Model
from ..core.stl import Conjunction, Predicate, Task, Temporal

_TOP_KEYS = {"name", "description", "dt", "horizon", "robots", "initial_state", "dynamics",
             "input_bound", "process_noise", "rho_min", "task", "cost", "base_law", "pi2",
             "recording", "deployment"}
_REQUIRED = {"name", "dt", "horizon", "robots", "initial_state", "rho_min", "task", "cost"}


def _keys(d, where: str, allowed: set, required: set = frozenset()):
    if not isinstance(d, dict):
        raise ConfigError(f"{where} = {d!r}: expected a mapping")
    unknown = sorted(set(d) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    missing = sorted(set(required) - set(d))
    if missing:
        raise ConfigError(f"{where}: missing key(s) {missing}")


def _number(v, where: str, *, positive=False, nonneg=False, allow=None):
    if allow is not None and isinstance(v, str) and v in allow:
        return allow[v]
    try:
        return checks.number(v, where, positive=positive, nonneg=nonneg)
    except ConfigError:
        if allow and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ConfigError(f"{where} = {v!r}: expected a finite number or one of "
                              f"{sorted(allow)}") from None
        raise


def _robot(v, where: str, R: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= R:
        raise ConfigError(f"{where} = {v!r}: expected a robot number in 1..{R}")
    return v - 1


def _vec2(v, where: str):
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ConfigError(f"{where} = {v!r}: expected [x, y] (two finite numbers)")
    try:
        return (checks.number(v[0], where), checks.number(v[1], where))
    except ConfigError:
        raise ConfigError(f"{where} = {v!r}: expected [x, y] (two finite numbers)") from None


def _per_robot(v, where: str, R: int, *, positive=False, nonneg=False) -> np.ndarray:
    if isinstance(v, (list, tuple)):
        if len(v) != R:
            raise ConfigError(f"{where} = {v!r}: expected one number or {R} numbers")
        return np.array([_number(c, f"{where}[{i}]", positive=positive, nonneg=nonneg)
                         for i, c in enumerate(v)])
    return np.full(R, _number(v, where, positive=positive, nonneg=nonneg))


_OPS = {"point": ("within", "outside"), "centroid": ("within", "outside"),
        "pair": ("at_most", "at_least")}


def _predicate(d, where: str, R: int) -> Predicate:
    if not isinstance(d, dict) or "type" not in d:
        raise ConfigError(f"{where} = {d!r}: expected a mapping with 'type' (one of "
                          f"['centroid', 'halfplane', 'pair', 'point'])")
    kind = d["type"]
    if not isinstance(kind, str):
        raise ConfigError(f"{where}.type = {kind!r}: expected one of "
                          f"['centroid', 'halfplane', 'pair', 'point']")
    if kind in _OPS and d.get("op") not in _OPS[kind]:
        raise ConfigError(f"{where}.op = {d.get('op')!r}: expected one of {list(_OPS[kind])}")
    if kind == "point":
        _keys(d, where, {"type", "robot", "op", "center", "radius"},
              {"robot", "op", "center", "radius"})
        return Predicate.near_point(_robot(d["robot"], f"{where}.robot", R),
                                    _vec2(d["center"], f"{where}.center"),
                                    checks.radius(d["radius"], f"{where}.radius"), R,
                                    within=d["op"] == "within")
    if kind == "pair":
        _keys(d, where, {"type", "robots", "op", "distance"}, {"robots", "op", "distance"})
        rb = d["robots"]
        if not isinstance(rb, list) or len(rb) != 2:
            raise ConfigError(f"{where}.robots = {rb!r}: expected [i, j]")
        return Predicate.pair_distance(_robot(rb[0], f"{where}.robots[0]", R),
                                       _robot(rb[1], f"{where}.robots[1]", R),
                                       _number(d["distance"], f"{where}.distance", nonneg=True), R,
                                       at_most=d["op"] == "at_most")
    if kind == "centroid":
        _keys(d, where, {"type", "robot", "others", "op", "radius"},
              {"robot", "others", "op", "radius"})
        others = d["others"]
        if not isinstance(others, list):
            raise ConfigError(f"{where}.others = {others!r}: expected a list of robot numbers")
        return Predicate.near_centroid(_robot(d["robot"], f"{where}.robot", R),
                                       [_robot(o, f"{where}.others", R) for o in others],
                                       checks.radius(d["radius"], f"{where}.radius"), R,
                                       within=d["op"] == "within")
    if kind == "halfplane":
        _keys(d, where, {"type", "robot", "normal", "offset"}, {"robot", "normal", "offset"})
        return Predicate.halfplane(_robot(d["robot"], f"{where}.robot", R),
                                   _vec2(d["normal"], f"{where}.normal"),
                                   _number(d["offset"], f"{where}.offset"), R)
    raise ConfigError(f"{where}.type = {kind!r}: expected one of "
                      f"['centroid', 'halfplane', 'pair', 'point']")


@dataclass(frozen=True)
class Subtask:
    """One temporal formula with its funnel, transform and weight ``beta_i``.

    ``name`` is the file's ``name:`` (``phi<i>``, 1-based, where none is given); it names the
    subtask in output, plots, topics (``/stl/<name>/funnel``) and summaries.
    """

    formula: Temporal
    funnel: Funnel
    transform: Transform
    weight: float
    name: str = ""


@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario; build it with ``load_scenario`` or ``Scenario.from_dict``.

    States stack the robots in order, ``x = [p_1; p_2; ...]``; inputs likewise (``m = n``).
    """

    name: str
    description: str
    dt: float
    horizon: float
    T: int
    robots: tuple[str, ...]
    x0: np.ndarray
    coupling: float
    graph: object
    input_bound: np.ndarray
    noise_std: np.ndarray
    rho_min: float
    subtasks: tuple[Subtask, ...]
    task: Task
    cost_name: str
    cost_params: dict
    base_law: BaseLaw
    pi2: PI2Config
    record_every: int = 10
    source: str | None = None
    #: the ``deployment:`` section (``core.conditions``); None where the file has none
    deployment: Conditions | None = None

    # ----- dimensions ----------------------------------------------------------------------
    @property
    def R(self) -> int:
        return len(self.robots)

    @property
    def n(self) -> int:
        return 2 * self.R

    @property
    def m(self) -> int:
        return 2 * self.R

    @property
    def has_noise(self) -> bool:
        return bool(np.any(self.noise_std > 0))

    @property
    def subtask_names(self) -> tuple[str, ...]:
        """Each subtask's name (its ``name:`` key, ``phi<i>`` where none is given)."""
        return tuple(st.name for st in self.subtasks)

    @property
    def stl(self) -> str:
        """The task as an STL string."""
        return self.task.text

    def robot_index(self, name: str) -> int:
        """0-based index of a robot given its name."""
        try:
            return self.robots.index(name)
        except ValueError:
            raise ConfigError(f"robot {name!r} is not one of {list(self.robots)}") from None

    @cached_property
    def robot_map(self) -> np.ndarray:
        """The subtask-to-robot map ``(number of subtasks, R)`` bool: robot ``r`` takes part in
        subtask ``j`` (``credit.subtask_robots``; what ``weighting: per_robot`` weighs by).
        """
        return subtask_robots(self.task.flat, len(self.subtasks))

    # ----- the compiled model ----------------------------------------------------------------
    @cached_property
    def model(self) -> Model:
        """The flat arrays the compiled kernels use (built once)."""
        t = np.arange(self.T + 1) * self.dt
        F = drift_matrix(self.R, self.coupling, self.graph)
        return Model(
            x0=self.x0.copy(), dt=self.dt, T=self.T, F=F, has_drift=bool(np.any(F != 0)),
            umax=self.input_bound.astype(float),
            pred=self.task.flat,
            gamma=np.ascontiguousarray(
                np.stack([s.funnel.gamma(t) for s in self.subtasks], axis=-1)),
            rho_max=np.array([s.funnel.rho_max for s in self.subtasks]),
            tparams=np.array([s.transform.params for s in self.subtasks]),
            mix=np.array([s.weight for s in self.subtasks]))

    def law(self, base_law: str | BaseLaw | None = None) -> BaseLaw:
        """Resolve a base-law name (or None for the scenario's own) to a ``BaseLaw``."""
        if base_law is None:
            return self.base_law
        if isinstance(base_law, BaseLaw):
            return base_law
        gain = self.base_law.gain if self.base_law.kind == "lin" else 1.0
        return BaseLaw(kind=base_law, gain=gain)

    # ----- public evaluation -----------------------------------------------------------------
    @property
    def cost_reads_psi(self) -> bool:
        """Whether the cost reads the per-time robustness ``rho_psi`` (``costs.READS_PSI``)."""
        return self.cost_name in READS_PSI

    def cost(self, x, u, *, rho_psi=None) -> np.ndarray:
        """The scenario's cost ``C(tau)`` of states (..., T+1, n) and inputs (..., T, m)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if u.shape[-2:] != (self.T, self.m) or x.shape[-2:] != (self.T + 1, self.n):
            raise ShapeError(f"expected x (..., {self.T + 1}, {self.n}) and u "
                             f"(..., {self.T}, {self.m}); got {x.shape} and {u.shape}")
        if rho_psi is None and self.cost_reads_psi:
            rho_psi = self.task.psi_robustness(x)
        fn = COSTS[self.cost_name][0]
        return fn(x, u, rho_psi=rho_psi, dt=self.dt, rho_min=self.rho_min, **self.cost_params)

    def noise(self, batch: int, rng: np.random.Generator) -> np.ndarray | None:
        """Velocity noise ``w`` for ``batch`` rollouts, ``(batch, T, n)``; None without noise."""
        if not self.has_noise:
            return None
        std = np.repeat(self.noise_std, 2)
        return rng.standard_normal((batch, self.T, self.n)) * std

    def rollout(self, theta=None, base_law=None, batch: int = 1, rng=None):
        """Closed-loop rollouts of the policy ``u_hat + cumsum(theta)``.

        Parameters
        ----------
        theta : None, (T, m) or (B, T, m) array
            Feedforward increments; None means zeros (the base law alone).
        base_law : None, 'ppc', 'lin', 'none' or BaseLaw
            None uses the scenario's.
        batch : int
            Number of rollouts when ``theta`` is None or ``(T, m)``.
        rng : numpy.random.Generator or None
            Source of process noise; None simulates without noise.

        Returns
        -------
        x : (B, T+1, n) array
        u : (B, T, m) array
        """
        if theta is None:
            theta = np.zeros((batch, self.T, self.m))
        theta = np.asarray(theta, dtype=float)
        if theta.shape == (self.T, self.m):
            theta = np.broadcast_to(theta, (batch, self.T, self.m))
        if theta.ndim != 3 or theta.shape[1:] != (self.T, self.m):
            raise ShapeError(f"theta must be (T, m) = ({self.T}, {self.m}) or (B, T, m); "
                             f"got {theta.shape}")
        law = self.law(base_law)
        noise = None if rng is None else self.noise(theta.shape[0], rng)
        return self.model.rollout(np.cumsum(theta, axis=1), noise, law.code, law.gain)

    # ----- construction ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, source: str | None = None) -> "Scenario":
        """Validate a parsed scenario mapping (see the module docstring for the keys)."""
        _keys(d, "scenario", _TOP_KEYS, _REQUIRED)
        name = d["name"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"name = {name!r}: expected a non-empty string")
        dt = _number(d["dt"], "dt", positive=True)
        horizon = _number(d["horizon"], "horizon", positive=True)
        T = int(round(horizon / dt))
        if T < 1 or abs(T * dt - horizon) > 1e-9 * max(1.0, horizon):
            raise ConfigError(f"horizon = {horizon} must be a whole number of steps dt = {dt}")
        robots = d["robots"]
        if (not isinstance(robots, list) or not robots
                or not all(isinstance(r, str) and r.isidentifier() for r in robots)
                or len(set(robots)) != len(robots)):
            raise ConfigError(f"robots = {robots!r}: expected a list of distinct names "
                              f"(letters, digits, underscores)")
        R = len(robots)
        x0 = d["initial_state"]
        if not isinstance(x0, list) or len(x0) != R:
            raise ConfigError(f"initial_state = {x0!r}: expected {R} positions [x, y]")
        x0 = np.array([_vec2(p, f"initial_state[{i}]") for i, p in enumerate(x0)]).ravel()

        dyn = d.get("dynamics", {}) or {}
        _keys(dyn, "dynamics", {"coupling", "graph"})
        coupling = _number(dyn.get("coupling", 0.0), "dynamics.coupling", nonneg=True)
        graph = dyn.get("graph", "complete")
        drift_matrix(R, coupling, graph)          # validates the graph
        umax = _per_robot(d.get("input_bound", 1.0), "input_bound", R, positive=True)
        pn = d.get("process_noise", {}) or {}
        _keys(pn, "process_noise", {"std"})
        noise_std = _per_robot(pn.get("std", 0.0), "process_noise.std", R, nonneg=True)
        rho_min = _number(d["rho_min"], "rho_min", nonneg=True)

        tasks = d["task"]
        if not isinstance(tasks, list) or not tasks:
            raise ConfigError(f"task = {tasks!r}: expected a non-empty list of temporal formulas")
        subtasks = []
        given_weights = [("weight" in t) if isinstance(t, dict) else False for t in tasks]
        if any(given_weights) and not all(given_weights):
            raise ConfigError("task[*].weight: give a weight for every subtask or for none")
        names = _subtask_names(tasks)
        for i, t in enumerate(tasks):
            w = f"task[{i}]"
            psi = t["psi"]
            if isinstance(psi, dict):
                psi = [psi]
            if not isinstance(psi, list) or not psi:
                raise ConfigError(f"{w}.psi = {psi!r}: expected a list of predicates")
            conj = Conjunction(tuple(_predicate(p, f"{w}.psi[{j}]", R) for j, p in enumerate(psi)))
            if not isinstance(t["temporal"], str):
                raise ConfigError(f"{w}.temporal = {t['temporal']!r}: expected a string such as "
                                  f"'F[0,7] G[0,inf]'")
            try:
                formula = Temporal.parse(t["temporal"], conj)
            except ConfigError as e:
                raise ConfigError(f"{w}.temporal: {e}") from None
            fd = t["funnel"]
            _keys(fd, f"{w}.funnel", {"rho_max", "gamma_0", "gamma_inf", "t_c"},
                  {"rho_max", "gamma_0", "gamma_inf"})
            sub = {"rho_min": rho_min}
            t_c_default = formula.b if formula.is_eventually and math.isfinite(
                formula.b) else horizon
            try:
                funnel = Funnel(
                    rho_max=_number(fd["rho_max"], f"{w}.funnel.rho_max", allow=sub),
                    gamma_0=_number(fd["gamma_0"], f"{w}.funnel.gamma_0", allow=sub),
                    gamma_inf=_number(fd["gamma_inf"], f"{w}.funnel.gamma_inf", allow=sub),
                    t_c=_number(fd.get("t_c", t_c_default), f"{w}.funnel.t_c", positive=True))
                td = t["transform"]
                _keys(td, f"{w}.transform", {"beta", "B", "xi_c"}, {"beta", "B", "xi_c"})
                transform = Transform(beta=_number(td["beta"], f"{w}.transform.beta"),
                                      B=_number(td["B"], f"{w}.transform.B"),
                                      xi_c=_number(td["xi_c"], f"{w}.transform.xi_c"))
            except ConfigError as e:
                msg = str(e)
                raise ConfigError(msg if msg.startswith(w) else f"{w}.{msg}") from None
            weight = (_number(t["weight"], f"{w}.weight", positive=True) if given_weights[i]
                      else 1.0 / len(tasks))
            subtasks.append(Subtask(formula, funnel, transform, weight, names[i]))
        if any(given_weights):
            total = sum(s.weight for s in subtasks)
            if abs(total - 1.0) > 1e-9:
                raise ConfigError(f"task[*].weight: the subtask weights beta_i sum to {total!r}; "
                                  f"they must sum to 1")
        task = Task(tuple(s.formula for s in subtasks), dt, T, R)

        cost_name, cost_params = make_cost(d["cost"], len(subtasks))
        bl = d.get("base_law", {"type": "ppc"}) or {}
        _keys(bl, "base_law", {"type", "gain", "mix"})
        subtasks = _mixed(subtasks, task, bl.get("mix", "uniform"), any(given_weights))
        if not isinstance(bl.get("type", "ppc"), str):
            raise ConfigError(f"base_law.type = {bl['type']!r}: expected one of "
                              f"['lin', 'none', 'ppc']")
        base_law = BaseLaw(kind=bl.get("type", "ppc"),
                           gain=_number(bl.get("gain", 1.0), "base_law.gain", nonneg=True))
        pi2 = _pi2_config(d.get("pi2", {}) or {})
        rec = d.get("recording", {}) or {}
        _keys(rec, "recording", {"every"})
        every = rec.get("every", 10)
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ConfigError(f"recording.every = {every!r}: expected an integer >= 0")
        deployment = None
        if d.get("deployment") is not None:
            ns = pn.get("std", 0.0)
            deployment = Conditions.from_dict(
                d["deployment"], default_noise=tuple(ns) if isinstance(ns, list) else ns
            ).check(dt, R)
        return cls(name=name, description=str(d.get("description", "")), dt=dt, horizon=horizon,
                   T=T, robots=tuple(robots), x0=x0, coupling=coupling, graph=graph,
                   input_bound=umax, noise_std=noise_std, rho_min=rho_min,
                   subtasks=tuple(subtasks), task=task, cost_name=cost_name,
                   cost_params=cost_params, base_law=base_law, pi2=pi2, record_every=every,
                   source=source, deployment=deployment)


#: Values of ``base_law.mix``: how the PPC law's ``beta_i`` are chosen (docs/decisions.md §22).
MIXES = ("uniform", "per_robot")


def _mixed(subtasks: list, task: Task, mix, given: bool) -> list:
    """The subtasks with the ``beta_i`` of ``base_law.mix``.

    ``uniform`` (the paper): ``beta_i = 1/M`` (or the file's ``weight``s). ``per_robot``:
    ``beta_i = 1 / max_{r in R_i} n_r`` with ``R_i`` the robots of subtask ``i`` and ``n_r``
    the number of subtasks robot ``r`` takes part in, so that a robot's own subtasks carry a
    total weight of at most one whatever the rest of the task (the paper's ``1/M`` when every
    robot takes part in every subtask).
    """
    if not isinstance(mix, str) or mix not in MIXES:
        raise ConfigError(f"base_law.mix = {mix!r}: expected one of {list(MIXES)}")
    if mix == "uniform":
        return subtasks
    if given:
        raise ConfigError("base_law.mix = 'per_robot' sets every beta_i: remove task[*].weight "
                          "or base_law.mix")
    rmap = subtask_robots(task.flat, len(subtasks))
    load = rmap.sum(axis=0)
    from dataclasses import replace
    return [replace(st, weight=1.0 / float(load[rmap[i]].max()))
            for i, st in enumerate(subtasks)]


def _subtask_names(tasks: list) -> list[str]:
    """The subtasks' ``name:`` keys (``phi<i>`` where none is given): distinct ROS name
    tokens, since they become topic names ``/stl/<name>/funnel``.
    """
    names = []
    for i, t in enumerate(tasks):
        w = f"task[{i}]"
        _keys(t, w, {"name", "temporal", "psi", "funnel", "transform", "weight"},
              {"temporal", "psi", "funnel", "transform"})
        name = t.get("name", f"phi{i + 1}")
        if not (isinstance(name, str) and name.isascii() and name[:1].isalpha()
                and all(c.isalnum() or c == "_" for c in name)):
            raise ConfigError(f"{w}.name = {name!r}: expected a name of letters, digits and "
                              f"underscores starting with a letter (it becomes a topic name)")
        if name in names:
            raise ConfigError(f"{w}.name = {name!r}: already the name of task[{names.index(name)}]"
                              f"; subtask names must differ")
        names.append(name)
    return names


def _pi2_config(p: dict) -> PI2Config:
    _keys(p, "pi2", {"iterations", "samples", "elite", "h", "cov_init", "cov_min", "lam",
                     "nesterov", "nesterov_restart", "cov_center", "sample_cov", "cov_structure",
                     "weighting", "temperature", "ess_target", "funnel_adapt", "funnel_step",
                     "funnel_max", "train_under", "risk"})
    kw = {k: v for k, v in p.items() if k not in ("lam", "risk")}
    risk = p.get("risk", {}) or {}
    _keys(risk, "pi2.risk", {"draws", "quantile"})
    for k in ("draws", "quantile"):
        if k in risk:
            kw[f"risk_{k}"] = risk[k]
    lam = p.get("lam", {}) or {}
    _keys(lam, "pi2.lam", {"schedule", "start", "end", "step", "min", "max", "margin"})
    for k in ("start", "end", "schedule", "step", "min", "max", "margin"):
        if k in lam:
            kw[f"lam_{k}"] = lam[k]
    for k in ("elite", "h", "cov_init", "cov_min", "lam_start", "lam_end", "lam_step", "lam_min",
              "lam_max", "lam_margin", "ess_target", "funnel_step", "funnel_max"):
        if k in kw:
            kw[k] = _number(kw[k], f"pi2.{k.replace('lam_', 'lam.')}")
    return PI2Config(**kw)


def load_scenario(path) -> Scenario:
    """Load and validate a scenario YAML file.

    Raises
    ------
    ConfigError
        With the key, the value and what was expected; also for a directory or a file that
        is not valid YAML (read with YAML 1.2 rules, ``yaml12``).
    FileNotFoundError
        If the file does not exist.
    """
    path = Path(path)
    d = yaml12.load_file(path)
    try:
        return Scenario.from_dict(d, source=str(path))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
