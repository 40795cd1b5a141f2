r"""The plant: the scenario's robots moved by velocity commands, one rollout (no rclpy).

``PlantCore`` holds the robots' poses and advances them one step ``dt`` at a time with the
commands of that step (``Twist`` fields ``linear.x, linear.y, angular.z`` per robot):

* ``holonomic``: ``u_i`` is the command turned from the robot's frame into the world frame
  (``cmd_frame = 'body'``; the heading stays at its initial value), and the step is the
  training simulator's, ``Model.integrate``: ``x_{t+1} = x_t + dt (f(x_t) + u_t + w_t)``
  with the consensus coupling ``f`` (so its controllers send ``u_i`` alone). With
  ``add_drift = False`` the plant leaves ``f`` out (``x_{t+1} = x_t + dt (u_t + w_t)``), like a
  real robot, and the controllers must add it.
* ``unicycle``: each robot is a unicycle (``unicycle.unicycle_step``); it cannot be pushed
  sideways by a velocity coupling, so the controllers add the drift (``add_drift`` must be
  False here). The axle starts where its look-ahead point (``look_ahead`` ahead) is the
  scenario's initial position.

Process noise ``w_t ~ N(0, std^2 I)`` is a velocity disturbance (docs/decisions.md §5), drawn from
the generator given, one ``(n,)`` draw per step.

**Latency** of ``d`` steps (``latency_steps``): the command of step ``k`` is computed from the
state of step ``k - d``; the steps before ``d`` use the start state (``core.conditions``, the
definition of ``stl-pi2 evaluate --latency`` and of ``Model.rollout(..., latency=d)``):

.. math:: u_k = \mathrm{sat}\big(\hat u(x_{\max(k-d, 0)}, t_k) + k_k\big) .

The plant realises it on the way from the robots to the controllers: ``seen_pose(i)`` is the
pose of step ``max(t - d, 0)``, what a controller that reads its poses ``d`` steps late has in
hand at step ``t``; the controllers compute the command of the step they are in (feedforward
``k_t``, funnel at ``t``) from it, and the plant applies it at once. The true poses
(``pose(i)``) are what the monitor judges. (Delaying the commands after the controller instead
would give ``u_k = u(x_{k-d}, t_{k-d})``, another policy: the feedforward shifted by ``d``.)

The lockstep's waits (``barrier.CommandBarrier``, ``barrier.StartGate``) are in ``barrier``.
``HeldCommands`` is the real-time alternative: the newest command of each robot, zero when it
is older than a timeout (what a robot's own watchdog does).

``lockstep_rollout`` is the whole deployment without ROS: the plant, one ``ControllerCore`` per
robot and a ``MonitorCore``, exchanging what the nodes exchange as messages, in the order the
lockstep plant node does.
"""

from __future__ import annotations

import numpy as np

from ..core.conditions import Conditions, disc_offsets
from ..errors import ConfigError
from ..scenario.loader import Scenario
from .barrier import MONITOR, CommandBarrier
from .timing import seconds_to_ns
from .unicycle import axle_of_point, body_to_world, unicycle_step

ROBOT_MODELS = ("holonomic", "unicycle")


def latency_steps(seconds: float, dt: float) -> int:
    """``d``: a latency in seconds as a whole number of steps of ``dt``, as
    ``core.conditions.Conditions.latency_steps`` reads a scenario's ``deployment.latency``.

    Raises
    ------
    ConfigError
        For a negative or non-finite latency, or one that is not a whole number of steps.
    """
    return Conditions(latency=seconds).latency_steps(dt)


class PlantCore:
    """See the module docstring.

    Parameters
    ----------
    scenario : Scenario
    robot_model : {'holonomic', 'unicycle'}
    add_drift : bool
        Whether the plant adds the consensus coupling (holonomic only).
    noise_std : (R,) array or float
        Velocity noise std per robot (m/s); 0 for none.
    rng : numpy.random.Generator or None
        Needed when there is noise.
    initial_yaw : (R,) array or None
        Headings at ``t = 0`` (rad); None for 0.
    look_ahead : float
        Unicycle: how far ahead of the axle the task point is (m).
    cmd_frame : {'body', 'world'}
        Frame of holonomic commands.
    latency_steps : int
        ``d >= 0``: ``seen_pose`` lags ``pose`` by ``d`` steps (see the module docstring).
    start_offset : float
        ``R_0 >= 0`` (m): each robot's start is ``p_i(0)`` moved by a point uniform in the disc
        of that radius, drawn from ``offset_rng`` (default ``rng``, before any noise) with the
        draw of ``stl-pi2 evaluate --start-offset`` (``core.conditions.disc_offsets``); 0:
        none.
    offset_rng : numpy.random.Generator or None
        The start offset's generator; the plant node gives ``streams.evaluation_offset_rng``
        (and ``evaluation_rng`` for the noise), so that seed ``S`` draws what run 0 of
        ``stl-pi2 evaluate --seed S`` draws.
    """

    def __init__(self, scenario: Scenario, *, robot_model: str = "holonomic",
                 add_drift: bool = True, noise_std=0.0, rng=None, initial_yaw=None,
                 look_ahead: float = 0.0, cmd_frame: str = "body",
                 latency_steps: int = 0, start_offset: float = 0.0, offset_rng=None):
        if robot_model not in ROBOT_MODELS:
            raise ConfigError(f"robot_model = {robot_model!r}: expected one of "
                              f"{list(ROBOT_MODELS)}")
        if robot_model == "unicycle" and add_drift and scenario.model.has_drift:
            raise ConfigError("add_drift = true with robot_model = 'unicycle': a unicycle cannot "
                              "be pushed sideways by the consensus coupling; let the controllers "
                              "add it (their add_drift: true) and set the plant's to false")
        if cmd_frame not in ("body", "world"):
            raise ConfigError(f"cmd_frame = {cmd_frame!r}: expected 'body' or 'world'")
        if isinstance(latency_steps, bool) or not isinstance(latency_steps, (int, np.integer)) \
                or latency_steps < 0:
            raise ConfigError(f"latency = {latency_steps!r} steps: expected a whole number "
                              f"of steps >= 0")
        self.latency_steps = int(latency_steps)
        self.scenario = scenario
        self.model = scenario.model
        self.robot_model = robot_model
        self.add_drift = bool(add_drift)
        self.cmd_frame = cmd_frame
        R = scenario.R
        std = np.broadcast_to(np.asarray(noise_std, dtype=float), (R,))
        if np.any(~np.isfinite(std)) or np.any(std < 0):
            raise ConfigError(f"noise_std = {noise_std!r}: expected numbers >= 0 (m/s)")
        self.noise_std = np.repeat(std, 2)
        if np.any(self.noise_std > 0) and rng is None:
            raise ValueError("process noise needs a numpy.random.Generator")
        self.rng = rng
        yaw = np.zeros(R) if initial_yaw is None or len(initial_yaw) == 0 else \
            np.asarray(initial_yaw, dtype=float)
        if yaw.shape != (R,) or not np.all(np.isfinite(yaw)):
            raise ConfigError(f"initial_yaw = {list(np.ravel(initial_yaw))!r}: expected {R} "
                              f"finite headings (rad), or none")
        self.yaw = yaw.copy()
        if isinstance(start_offset, bool) or not np.isfinite(start_offset) or start_offset < 0:
            raise ConfigError(f"start_offset = {start_offset!r}: expected a number >= 0 (m)")
        offset_rng = rng if offset_rng is None else offset_rng
        if start_offset > 0 and offset_rng is None:
            raise ValueError("a start offset needs a numpy.random.Generator")
        #: the start of the task points, ``p(0)`` plus the drawn offset, ``(n,)``
        self.x0 = scenario.x0.copy()
        if start_offset > 0:
            self.x0 += disc_offsets(offset_rng, 1, R, float(start_offset))[0]
        self.x = self.x0.copy()
        if robot_model == "unicycle":
            for i in range(R):
                self.x[2 * i:2 * i + 2] = axle_of_point(self.x0[2 * i:2 * i + 2],
                                                        yaw[i], look_ahead)
        #: steps taken; the rollout ends at T
        self.t = 0
        #: the poses of the last ``d + 1`` steps, ``[(x (n,), yaw (R,))]``, newest last
        self._past = [(self.x.copy(), self.yaw.copy())]
        # load (or compile) the kernel now, not within the first step of a real-time rollout
        self.model.integrate(self.x[None], np.zeros((1, scenario.n)), None)

    @property
    def done(self) -> bool:
        return self.t >= self.scenario.T

    def pose(self, i: int) -> tuple[float, float, float]:
        """``(x, y, yaw)`` of robot ``i`` (0-based)."""
        return float(self.x[2 * i]), float(self.x[2 * i + 1]), float(self.yaw[i])

    def seen_pose(self, i: int) -> tuple[float, float, float]:
        """The pose of robot ``i`` at step ``max(t - d, 0)``: what a controller ``d`` steps
        late has (``pose(i)`` without latency).
        """
        x, yaw = self._past[0]
        return float(x[2 * i]), float(x[2 * i + 1]), float(yaw[i])

    def noise(self) -> np.ndarray | None:
        if not np.any(self.noise_std > 0):
            return None
        return self.rng.standard_normal(self.scenario.n) * self.noise_std

    def step(self, commands) -> None:
        """Advance one step; robot ``i`` gets ``commands[i] = (linear_x, linear_y, angular_z)``."""
        if self.done:
            raise RuntimeError(f"the rollout has ended at step {self.scenario.T}")
        commands = np.asarray(commands, dtype=float)
        R, dt = self.scenario.R, self.scenario.dt
        if commands.shape != (R, 3):
            raise ValueError(f"expected commands of shape ({R}, 3), got {commands.shape}")
        w = self.noise()
        if self.robot_model == "unicycle":
            wz = np.zeros(self.scenario.n) if w is None else w
            for i in range(R):
                x, y, yaw = unicycle_step(self.x[2 * i], self.x[2 * i + 1], self.yaw[i],
                                          commands[i, 0], commands[i, 2], dt,
                                          (wz[2 * i], wz[2 * i + 1]))
                self.x[2 * i], self.x[2 * i + 1], self.yaw[i] = x, y, yaw
        else:
            u = np.empty(self.scenario.n)
            for i in range(R):
                vx, vy = float(commands[i, 0]), float(commands[i, 1])
                if self.cmd_frame == "body":
                    vx, vy = body_to_world(vx, vy, self.yaw[i])
                u[2 * i], u[2 * i + 1] = vx, vy
            if self.add_drift:
                self.x = self.model.integrate(self.x[None], u[None],
                                              None if w is None else w[None])[0]
            else:
                self.x = self.x + dt * (u if w is None else u + w)
        self.t += 1
        self._past.append((self.x.copy(), self.yaw.copy()))
        if len(self._past) > self.latency_steps + 1:
            del self._past[0]


class HeldCommands:
    """The newest command of each robot, zero once older than ``timeout_s`` (real time)."""

    def __init__(self, robots, timeout_s: float):
        if not timeout_s > 0:
            raise ValueError(f"command timeout {timeout_s!r} s must be > 0")
        self.robots = tuple(robots)
        self.timeout_ns = seconds_to_ns(timeout_s)
        self._latest: dict[str, tuple[int, tuple]] = {}

    def update(self, robot: str, now_ns: int, command) -> None:
        if robot in self.robots:
            self._latest[robot] = (int(now_ns), tuple(command))

    def current(self, now_ns: int) -> list[tuple]:
        """One ``(linear_x, linear_y, angular_z)`` per robot, zero for a silent robot."""
        out = []
        for r in self.robots:
            got = self._latest.get(r)
            if got is None or now_ns - got[0] > self.timeout_ns:
                out.append((0.0, 0.0, 0.0))
            else:
                out.append(got[1])
        return out


def lockstep_rollout(run, plant: PlantCore, settings, *, add_drift: bool,
                     look_ahead: float = 0.0):
    """Deploy ``run`` on ``plant`` in lockstep, without ROS; returns the ``MonitorCore``.

    The messages of the nodes, in the order the lockstep plant node allows them: per step the
    true poses to the monitor and the (``latency``-late) seen poses to the controllers; each
    controller's command to the barrier and its input to the monitor; the monitor's
    acknowledgement to the barrier; then the plant steps.

    Parameters
    ----------
    run : DeployedRun
    plant : PlantCore
        At step 0.
    settings : controller.CommandSettings
        Of every robot.
    add_drift : bool
        The controllers' (see ``policy``).
    look_ahead : float
        The monitor's (``settings.look_ahead`` for unicycles, 0 for holonomic robots).

    Returns
    -------
    monitor.MonitorCore
        With the sampled trace (``trace.x``), the inputs and its ``verdict``.
    """
    from .controller import ControllerCore
    from .monitor import MonitorCore

    s = run.scenario
    topics = {r: f"/{r}/pose" for r in s.robots}
    cores = [ControllerCore(run, r, settings, add_drift=add_drift, pose_timeout=1.0,
                            topics=topics, sync=True) for r in s.robots]
    monitor = MonitorCore(s, topics, look_ahead=look_ahead, sync=True, run_dir=str(run.run_dir))
    barrier = CommandBarrier(s.robots, acks=(MONITOR,))
    for node in (*cores, monitor):
        node.on_start(0)
    step_ns = cores[0].clock.step_ns
    while True:
        stamp = plant.t * step_ns
        barrier.expect(stamp)
        for i, r in enumerate(s.robots):               # the poses of the step
            monitor.on_pose(r, *plant.pose(i), stamp, stamp)
            seen = plant.seen_pose(i)
            for core in cores:
                cmd = core.on_pose(r, *seen, stamp, stamp)
                if cmd is not None:
                    barrier.offer(core.robot, cmd.stamp_ns,
                                  (cmd.linear_x, cmd.linear_y, cmd.angular_z))
                    if cmd.mode != "horizon":
                        monitor.on_input(core.robot, cmd.stamp_ns, cmd.input)
        for ack in monitor.take_acks():
            barrier.offer(MONITOR, ack)
        if plant.done:
            return monitor
        if barrier.missing:
            raise RuntimeError(f"step {plant.t}: nothing from {barrier.missing}")
        plant.step(barrier.ordered())
