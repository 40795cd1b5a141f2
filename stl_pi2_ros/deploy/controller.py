"""The deploy-mode controller of one robot as a plain class: poses and clock in, a command out.

``ControllerCore`` is everything ``nodes/deploy_controller.py`` does except the messages. Per
event (a start, a pose, a timer tick, all with the node's clock as integer nanoseconds) it
decides whether a command is due and which:

1. **Due.** By the clock (``sync = False``, real robots): step ``k = floor((now - t_0)/dt)``
   at each tick, once per step. In lockstep with a plant (``sync = True``): step ``k`` is due
   when every needed pose carries a stamp of step ``k`` or later, so the command of step ``k``
   uses the poses of step ``k``, whatever order the clock and the poses arrive in.
2. **Zero** after the horizon (``k >= T``) and whenever a needed pose is stale (``PoseBook``);
   the robots that became stale or fresh again are reported, for the node to warn.
3. **Drive.** The state ``x`` from the needed robots' task points (the pose, or in unicycle mode
   its look-ahead point), the policy's velocity (``DeployPolicy.velocity``) with the feedforward
   of the plan in force (``PlanBook``: the learned plan until a replanner's plan arrives,
   ``on_plan``; plans switch at step boundaries), then the robot's
   command: holonomic ``(v_x, v_y)`` in the robot's frame (``cmd_frame = 'body'``, REP 103) or
   the world frame; unicycle ``(v, omega)`` of the look-ahead transformation.

Every pose passes the ``PoseFilter`` first (``pose_filter``): a rejected pose is counted and
never reaches the ``PoseBook``, so it moves nothing and does not reset the stale-pose timer.

Each command carries the **input** it realises, ``Command.input``: the single-integrator input
``u_{i,t}`` of the robot's task point, drift excluded, in the world frame, the quantity the
scenario's cost is a function of. Holonomic: the policy's ``u_{i,t}``. Unicycle: the velocity
``J(theta)(v, omega)`` the sent ``(v, omega)`` give the look-ahead point, minus ``f_i(x)`` when
the controller adds it; ``u_{i,t}`` itself unless the speed limits scale the command. The node
publishes it for the monitor, whose cost is then the cost of the commands actually sent.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ConfigError
from .planbook import PlanBook
from .policy import DeployPolicy
from .pose_filter import PoseFilter, Rejection
from .replan_loop import PRESTART_STAMP
from .run import DeployedRun
from .timing import PoseBook, StaleWatch, StepClock, step_of_poses
from .unicycle import look_ahead_point, point_velocity, unicycle_command, world_to_body

CMD_MODES = ("holonomic", "unicycle")
CMD_FRAMES = ("body", "world")


@dataclass
class Command:
    """One command to publish.

    ``linear_x, linear_y, angular_z`` are the ``Twist`` fields; ``u`` is the policy's
    single-integrator velocity of the task point (world frame, drift included when the
    controller adds it); ``input`` the input it realises (module docstring); ``mode`` is
    ``drive``, ``stale`` or ``horizon``.
    """

    step: int
    stamp_ns: int
    mode: str
    linear_x: float = 0.0
    linear_y: float = 0.0
    angular_z: float = 0.0
    u: np.ndarray = field(default_factory=lambda: np.zeros(2))
    input: np.ndarray = field(default_factory=lambda: np.zeros(2))
    newly_stale: list = field(default_factory=list)
    fresh_again: list = field(default_factory=list)


@dataclass(frozen=True)
class CommandSettings:
    """How a robot takes its command; checked on construction.

    Parameters
    ----------
    cmd_mode : {'holonomic', 'unicycle'}
    look_ahead : float
        ``l`` (m, > 0), unicycle mode.
    max_linear, max_angular : float
        Speed limits (m/s, rad/s, > 0), unicycle mode.
    cmd_frame : {'body', 'world'}
        Frame of a holonomic command.
    """

    cmd_mode: str = "holonomic"
    look_ahead: float = 0.1
    max_linear: float = 1.0
    max_angular: float = 4.0
    cmd_frame: str = "body"

    def __post_init__(self):
        if self.cmd_mode not in CMD_MODES:
            raise ConfigError(f"cmd_mode = {self.cmd_mode!r}: expected one of {list(CMD_MODES)}")
        if self.cmd_frame not in CMD_FRAMES:
            raise ConfigError(f"cmd_frame = {self.cmd_frame!r}: expected one of "
                              f"{list(CMD_FRAMES)}")
        for name in ("look_ahead", "max_linear", "max_angular"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0 and np.isfinite(v)):
                raise ConfigError(f"{name} = {v!r}: expected a finite number > 0")

    @property
    def task_offset(self) -> float:
        """How far ahead of the pose the task point is: ``l`` for unicycles, else 0."""
        return self.look_ahead if self.cmd_mode == "unicycle" else 0.0


class ControllerCore:
    """See the module docstring.

    Parameters
    ----------
    run : DeployedRun
    robot : str
        Name of the robot (one of the scenario's).
    settings : CommandSettings
    add_drift : bool
        Send ``f_i(x) + u_i`` (True, real robots) or ``u_i`` (a plant that adds the coupling).
    pose_timeout : float
        Seconds after which a pose is stale.
    topics : dict robot -> topic
        Where each robot's pose comes from (for the warnings).
    sync : bool
        Lockstep: a step is due when the needed poses of that step are in.
    pose_filter : PoseFilter or None
        The checks every pose passes; None: the defaults, with ``settings.max_linear``.
    wait_for_plan : bool
        Lockstep with a replanner: step 0 is not due before the pre-start plan (first step 0)
        is in, so the command of step 0 is the replanned one, as in ``closed_loop``.
    """

    def __init__(self, run: DeployedRun, robot: str, settings: CommandSettings, *,
                 add_drift: bool, pose_timeout: float, topics: dict[str, str], sync: bool,
                 pose_filter: PoseFilter | None = None, wait_for_plan: bool = False):
        s = run.scenario
        self.scenario = s
        self.robot = robot
        self.index = s.robot_index(robot)
        self.settings = settings
        self.sync = bool(sync)
        self.policy = DeployPolicy(run, self.index, add_drift=add_drift)
        self.needed = tuple(s.robots[i] for i in self.policy.needed)
        self.clock = StepClock(s.dt, s.T)
        self.poses = PoseBook(s.robots, topics, pose_timeout)
        self.filter = pose_filter if pose_filter is not None else PoseFilter(
            s.robots, max_linear=settings.max_linear, topics=topics)
        #: the rejections since the node last took them (``take_rejections``)
        self._rejections: list[Rejection] = []
        self.watch = StaleWatch()
        #: commands decided, by mode
        self.counts = {"drive": 0, "stale": 0, "horizon": 0}
        #: the plans to follow (``deploy.replan``); the learned plan until one arrives
        self.plans = PlanBook(run.kff)
        self.wait_for_plan = bool(wait_for_plan)
        #: plans that came before the start (the pre-start plan), for the start's book
        self._early: list = []
        self._initial_in = False

    # ----- events ----------------------------------------------------------------------------
    def on_start(self, t0_ns: int) -> bool:
        """A start message; True if it (re)starts the policy (and the learned plan)."""
        new = self.clock.start(t0_ns)
        if new:
            self.plans = PlanBook(self.policy.run.kff)
            self._initial_in = False
            early, self._early = self._early, []
            for plan in early:
                self.on_plan(plan)
        return new

    def on_pose(self, robot: str, x: float, y: float, yaw: float, stamp_ns: int,
                now_ns: int, frame_id: str = "world", *, decide: bool = True) -> Command | None:
        """A pose of ``robot``; in lockstep it may complete a step (then its command).

        A pose the filter rejects is dropped here (see ``take_rejections``). With ``decide``
        false (a controller that is not active) the pose is kept but no step is decided, so
        none is handed out unsent.
        """
        if robot not in self.scenario.robots:
            return None
        rejected = self.filter.check(robot, x, y, yaw, stamp_ns, frame_id, now_ns)
        if rejected is not None:
            self._rejections.append(rejected)
            return None
        self.poses.update(robot, x, y, yaw, stamp_ns, now_ns)
        if not (decide and self.sync) or robot not in self.needed:
            return None
        return self._due(self._pose_step(), now_ns)

    def on_plan(self, plan) -> bool:
        """A replanner's ``Plan``; True if kept (a command adopts it at its step boundary).

        Before the start it is kept for the start's book. A plan stamped 0 (the pre-start
        cycle's, ``replan_loop.PRESTART_STAMP``) counts its latency from ``t_0``. In lockstep
        with ``wait_for_plan`` the node should then ``on_tick``: step 0 may have become due.
        """
        if not self.clock.started:
            self._early.append(plan)
            return True
        if plan.stamp_ns == PRESTART_STAMP:
            plan = replace(plan, stamp_ns=self.clock.t0_ns)
        kept = self.plans.offer(plan)
        if kept and plan.first_step == 0:
            self._initial_in = True
        return kept

    def plan_stats(self) -> dict:
        """``{robot, replans, latencies_ms, adopted_steps}``: the plans adopted (``PlanBook``)."""
        return {"robot": self.robot, "replans": self.plans.replans,
                "latencies_ms": list(self.plans.latencies_ms),
                "adopted_steps": list(self.plans.adopted_steps)}

    def on_tick(self, now_ns: int) -> Command | None:
        """A timer tick; by the clock, the command of the current step if it is new."""
        if self.sync:
            return self._due(self._pose_step(), now_ns)
        return self._due(self.clock.step_at(now_ns), now_ns)

    def take_rejections(self) -> list[Rejection]:
        """The poses rejected since the last call (the node warns for the ``first`` ones)."""
        out, self._rejections = self._rejections, []
        return out

    # ----- decisions -------------------------------------------------------------------------
    def _pose_step(self) -> int | None:
        return step_of_poses(self.clock, self.poses, self.needed)

    def _due(self, k: int | None, now_ns: int) -> Command | None:
        if self.sync and self.wait_for_plan and not self._initial_in:
            return None                              # the pre-start plan first
        k = self.clock.next_due(k)
        if k is None:
            return None
        return self.decide(k, now_ns)

    def task_point(self, robot: str) -> np.ndarray:
        """The position of ``robot`` for the task: its pose, or the look-ahead point."""
        p = self.poses.poses[robot]
        return look_ahead_point(p.x, p.y, p.yaw, self.settings.task_offset)

    def decide(self, k: int, now_ns: int) -> Command:
        """The command of step ``k`` at ``now`` (see the module docstring)."""
        stamp = self.clock.stamp_ns(k)
        stale = self.poses.stale(self.needed, now_ns)
        new, back = self.watch.observe(stale)
        if not self.clock.drives(k):
            mode = "horizon"
        elif stale:
            mode = "stale"
        else:
            mode = "drive"
        self.counts[mode] += 1
        cmd = Command(step=k, stamp_ns=stamp, mode=mode, newly_stale=new, fresh_again=back)
        if mode != "drive":
            return cmd
        idx = {name: i for i, name in enumerate(self.scenario.robots)}
        x = self.policy.state({idx[r]: self.task_point(r) for r in self.needed})
        # in lockstep a step's command is decided at the step's time (the node's clock may
        # still lag behind the plant's /clock): so the plan latencies are exact too
        kff = self.plans.feedforward(k, stamp if self.sync else now_ns)
        u, u_i = self.policy.velocity_and_command(x, k, kff)
        cmd.u = u
        cmd.input = u_i
        own = self.poses.poses[self.robot]
        st = self.settings
        if st.cmd_mode == "unicycle":
            cmd.linear_x, cmd.angular_z = unicycle_command(u, own.yaw, st.look_ahead,
                                                           st.max_linear, st.max_angular)
            cmd.input = point_velocity(cmd.linear_x, cmd.angular_z, own.yaw,
                                       st.look_ahead) - (u - u_i)
        elif st.cmd_frame == "body":
            cmd.linear_x, cmd.linear_y = world_to_body(float(u[0]), float(u[1]), own.yaw)
        else:
            cmd.linear_x, cmd.linear_y = float(u[0]), float(u[1])
        return cmd
