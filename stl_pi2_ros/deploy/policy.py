r"""The deploy-mode command of one robot: the trained policy, evaluated at one state and time.

.. math:: u_{i,t} = \mathrm{sat}_i\big(\hat u_i(x_t, t) + k_{t,i}\big), \qquad
          v_{i,t} = \begin{cases} f_i(x_t) + u_{i,t} & \text{the controller adds the drift}
          \\ u_{i,t} & \text{the plant adds it} \end{cases}

``u`` is exactly what the training rollout applies: it is computed by ``rollout.Model.commands``,
the row kernels of the fused rollout, for a batch of one state. ``v`` is the velocity to send:

* A robot that is sent a velocity moves with that velocity, so to move as the paper's robots do
  (``x' = f(x) + u``, ``f`` the consensus coupling) it must be sent ``f_i(x) + u_i``; the
  controller can compute ``f_i`` since it has its neighbours' poses (``add_drift = True``, the
  default for real robots).
* The project's plant (``nodes/plant.py``) adds the coupling itself, as the training simulator
  does, so its controllers send ``u_i`` alone (``add_drift = False``).

Symbols
-------
=================  ==============  =========================================================
paper              code            meaning
=================  ==============  =========================================================
``x_t``            ``x``           stacked positions of all robots at step ``t``, (n,)
``u_hat_i``        (kernel)        base law of robot ``i`` (PPC, LIN or none)
``k_{t,i}``        ``kff[t]``      learned feedforward at step ``t``
``sat_i``          (kernel)        projection onto ``||u_i|| <= umax_i``
``f_i(x)``         ``drift``       rows ``2i, 2i+1`` of ``F x``, ``F = -c (L kron I_2)``
``T``              ``T``           policy steps; no command is defined for ``t >= T``
=================  ==============  =========================================================

Which poses a controller needs (``needed_robots``): its own; every robot that appears in a
subtask in which it appears (pair and centroid predicates, and the other predicates of the same
conjunction, whose smooth minimum mixes them); with ``add_drift`` also its neighbours in the
consensus graph. The base law of robot ``i`` does not depend on the positions of other robots:
the kernels multiply every other subtask's gradient by a zero weight (a test checks this with
garbage in the other slots), so they are filled with the initial state.
"""

from __future__ import annotations

import numpy as np

from ..errors import ShapeError
from ..scenario.loader import Scenario
from .run import DeployedRun


def subtask_robots(scenario: Scenario) -> list[frozenset[int]]:
    """The robots (0-based) each subtask's predicates involve, in subtask order."""
    out = []
    for s in scenario.subtasks:
        out.append(frozenset(r for p in s.formula.psi.predicates
                             for r, w in enumerate(p.weights) if w != 0.0))
    return out


def needed_robots(scenario: Scenario, robot: int, *, add_drift: bool) -> tuple[int, ...]:
    """The robots whose poses the controller of ``robot`` (0-based) needs, sorted.

    See the module docstring. With ``add_drift`` the robots ``j`` with ``F[2 robot, 2 j] != 0``
    (the consensus neighbours) are added.
    """
    need = {robot}
    for members in subtask_robots(scenario):
        if robot in members:
            need |= members
    if add_drift:
        F = scenario.model.F
        need |= {j for j in range(scenario.R) if F[2 * robot, 2 * j] != 0.0}
    return tuple(sorted(need))


class DeployPolicy:
    """The trained policy of one robot (see the module docstring).

    Parameters
    ----------
    run : DeployedRun
    robot : int
        0-based index of the robot.
    add_drift : bool
        Whether ``velocity`` adds ``f_i(x)``.
    """

    def __init__(self, run: DeployedRun, robot: int, *, add_drift: bool):
        s = run.scenario
        if not 0 <= robot < s.R:
            raise ValueError(f"robot index {robot} outside 0..{s.R - 1}")
        self.run = run
        self.scenario = s
        self.robot = robot
        self.add_drift = bool(add_drift)
        self.model = s.model
        self.T = s.T
        self.needed = needed_robots(s, robot, add_drift=self.add_drift)
        self._range = (robot, robot + 1)
        self._F_rows = np.ascontiguousarray(self.model.F[2 * robot:2 * robot + 2])
        # load (or compile) the kernel now, not within the first step
        self.command(self.model.x0, 0)

    def state(self, positions: dict[int, np.ndarray]) -> np.ndarray:
        """The state ``x (n,)`` from the needed robots' positions ``{robot: (2,)}``.

        Robots not needed keep their initial position (the command does not depend on them).

        Raises
        ------
        KeyError
            If a needed robot has no position.
        """
        x = self.model.x0.copy()
        for r in self.needed:
            x[2 * r:2 * r + 2] = positions[r]
        return x

    def command(self, x: np.ndarray, t: int, kff_t: np.ndarray | None = None) -> np.ndarray:
        """``u_{i,t}``, shape (2,): the training rollout's command; zero outside ``0 <= t < T``.

        Parameters
        ----------
        x : (n,) array
            Positions of all robots (metres); only the needed ones matter.
        t : int
            Step since the start (``t dt`` seconds).
        kff_t : (m,) array, optional
            The feedforward ``k_t`` of a replanned plan (``PlanBook``); None: the learned one.
        """
        if not 0 <= t < self.T:
            return np.zeros(2)
        x = np.asarray(x, dtype=float)
        if x.shape != (self.scenario.n,):
            raise ShapeError(f"expected a state of shape ({self.scenario.n},), got {x.shape}")
        law = self.run.law
        k_t = self.run.kff[t] if kff_t is None else np.asarray(kff_t, dtype=float)
        return self.model.commands(x[None], t, k_t[None], law.code, law.gain,
                                   robots=self._range)[0]

    def drift(self, x: np.ndarray) -> np.ndarray:
        """``f_i(x)``, shape (2,): this robot's consensus drift (m/s)."""
        return self._F_rows @ np.asarray(x, dtype=float)

    def velocity(self, x: np.ndarray, t: int, kff_t: np.ndarray | None = None) -> np.ndarray:
        """The velocity to send, (2,): ``f_i(x) + u_{i,t}`` with ``add_drift``, else ``u_{i,t}``.

        Zero outside ``0 <= t < T``: the policy ends at the horizon, and so does the drift
        compensation (the robot stops).
        """
        return self.velocity_and_command(x, t, kff_t)[0]

    def velocity_and_command(self, x: np.ndarray, t: int, kff_t: np.ndarray | None = None
                             ) -> tuple[np.ndarray, np.ndarray]:
        """``(velocity(x, t), command(x, t))`` with one kernel call: what to send, and the
        input ``u_{i,t}`` it carries (drift excluded).
        """
        u = self.command(x, t, kff_t)
        if self.add_drift and 0 <= t < self.T:
            return self.drift(x) + u, u
        return u, u
