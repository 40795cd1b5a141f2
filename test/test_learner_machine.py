"""The learner's state machine without ROS: a fake graph answers its calls from a queue.

The fake does what the simulators and controllers do (the compiled rollout per shard, the
robots' own ``RobotLearner``s with ``learning: robots``) and can lose a robot, refuse, or stay
silent; the clock is the test's.
"""

from collections import deque

import numpy as np
import pytest

from stl_pi2_ros import Trainer, train
from stl_pi2_ros.core.decentral import RobotLearner, SyncError
from stl_pi2_ros.graph.learner_machine import RECALL_DELAY, LearnerMachine
from stl_pi2_ros.graph.protocol import BlockReport, Trajectory
from stl_pi2_ros.training.runner import rows_noise

RUN = 77


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class FakeGraph:
    """Simulators and controllers behind a queue of replies; ``pump`` delivers them."""

    def __init__(self, scenario, seed, S):
        self.s, self.seed, self.S = scenario, seed, S
        self.queue = deque()
        self.machine = None
        self.missing = []                 # what peers_missing answers
        self.dead = set()                 # robots whose controllers are gone
        self.silent = False               # simulators that never answer
        self.refuse_runs = 0              # run_batch refusals to give before starting
        self.fail_once = set()            # (batch, attempt) tries that time out once
        self.robots = {}                  # (shard, r) -> RobotLearner
        self.respawn_at = {}              # (batch, attempt) -> robot respawned just before it
        self.restored = []                # what send_restore was given
        self.logged, self.recorded, self.closed, self.deployments = [], [], [], []
        self.progress_tries, self.sent, self.kff = [], [], {}

    # ----- LearnerIO -------------------------------------------------------------------------
    def peers_missing(self):
        return list(self.missing)

    def send(self, job):
        self.sent.append((job.batch.index, job.attempt))
        tr = self.machine.trainer
        b = job.batch
        for k in job.shards:
            lo, hi = job.bounds[k]
            if not tr.remote:
                self.kff[k] = b.kff[lo:hi]
                continue
            parts = []
            if (b.index, job.attempt) in self.respawn_at:      # a new process: no block
                r = self.respawn_at.pop((b.index, job.attempt))
                self.robots[(k, r)] = RobotLearner(self.s.T, r, tr.config)
            for r in range(self.s.R):
                if r in self.dead:
                    continue
                rl = self.robots.setdefault((k, r), RobotLearner(self.s.T, r, tr.config))
                up = job.update
                try:
                    rl.prepare(RUN, self.seed, b.index, job.draws, b.size, job.updates,
                               None if up is None else up.w, bool(up and up.restart))
                except SyncError:
                    self.queue.append(("lost", k, r))           # as the controller says
                    continue
                parts.append(rl.kff[lo:hi])
                n, theta, cov = rl.report()
                self.queue.append(("block", k, BlockReport(RUN, b.index, n, r), theta, cov))
            self.kff[k] = np.concatenate(parts, axis=2) if len(parts) == self.s.R else None

    def call_run(self, shard, ident):
        if self.silent:
            return
        if self.refuse_runs:
            self.refuse_runs -= 1
            self.queue.append(("run", shard, ident, False, "no new batch spec"))
            return
        self.queue.append(("run", shard, ident, True, ""))
        run, batch, attempt = ident
        if self.dead or (batch, attempt) in self.fail_once or self.kff.get(shard) is None:
            self.fail_once.discard((batch, attempt))
            missing = [self.s.robots[r] for r in sorted(self.dead)] or ["robot1"]
            self.queue.append(("event", shard, {"event": "timeout", "run": run, "batch": batch,
                                                "attempt": attempt, "step": 0,
                                                "missing": missing,
                                                "reason": f"no command from {missing[0]}"}))
            return
        job = self.machine.job
        lo, hi = job.bounds[shard]
        law = self.machine.trainer.law
        w = rows_noise(self.s, self.seed, batch, job.batch.n_samples, lo, hi)
        x, u = self.s.model.rollout(np.ascontiguousarray(self.kff[shard]), w, law.code, law.gain)
        self.queue.append(("traj", shard, Trajectory(run, batch, attempt, lo, self.s.T), x, u))

    def call_reset(self, shard, ident):
        self.queue.append(("reset", shard, ident))

    def record(self, batch, x, u, entry):
        tr = self.machine.trainer
        self.recorded.append((entry["iteration"], tr.entry_theta.copy(), tr.pi2.theta.copy(),
                              tr.pi2.cov.copy(), tr.pi2.k))

    def progress(self, entry, batch, tries, wall_s):
        self.progress_tries.append(tries)

    def deployment(self, index, x, u):
        self.deployments.append((index, x.shape))

    def close(self, status):
        self.closed.append(status)

    def log(self, level, text):
        self.logged.append((level, text))

    def send_restore(self, shard, robot, batch, updates, draws, size, theta, theta_hat, cov,
                     alpha):
        self.restored.append((shard, robot, batch, updates))
        self.robots[(shard, robot)].restore(RUN, self.seed, batch, updates, draws, size, theta,
                                            theta_hat, cov, alpha)

    # ----- the executor ----------------------------------------------------------------------
    def pump(self, until=lambda: False):
        m = self.machine
        while self.queue and not until():
            kind, shard, *rest = self.queue.popleft()
            if kind == "run":
                m.on_run_reply(shard, *rest)
            elif kind == "traj":
                m.on_trajectory(shard, *rest)
            elif kind == "block":
                m.on_block(shard, *rest)
            elif kind == "event":
                m.on_sim_event(shard, *rest)
            elif kind == "reset":
                m.on_reset_reply(shard, *rest)
            elif kind == "lost":
                m.on_lost_state(shard, *rest)


def make(scenario, *, S=1, learning="central", seed=3, deploy=False, max_retries=2,
         **overrides):
    clock = Clock()
    graph = FakeGraph(scenario, seed, S)
    tr = Trainer(scenario, seed=seed, learning=learning, **overrides)
    graph.machine = LearnerMachine(tr, graph, run=RUN, shards=S, clock=clock,
                                   startup_timeout=5.0, batch_timeout=10.0,
                                   max_retries=max_retries, deploy=deploy, deploy_pause=0.5)
    return graph, graph.machine, clock


def drive(graph, clock, until, steps=400, dt=0.02):
    for _ in range(steps):
        graph.machine.tick()
        graph.pump(until)
        if until():
            return
        clock.t += dt
    raise AssertionError(f"not reached: status {graph.machine.status}, "
                         f"error {graph.machine.error}")


def strip(history):
    return [{k: v for k, v in h.items() if k != "wall_s"} for h in history]


KW = dict(iterations=3, samples=6)


@pytest.mark.parametrize("S", [1, 2])
def test_central_through_the_machine_equals_train(consensus, S):
    graph, m, clock = make(consensus, S=S, **KW)
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished" and graph.closed == ["finished"]
    ref = train(consensus, seed=3, **KW)
    np.testing.assert_array_equal(m.trainer.result().theta, ref.theta)
    assert strip(m.trainer.history) == strip(ref.history)
    assert [r[0] for r in graph.recorded] == [0, 1, 2, 3]
    assert graph.sent == [(1, 0), (2, 0), (3, 0), (4, 0)]


@pytest.mark.parametrize("S", [1, 2])
def test_learning_on_the_robots_through_the_machine_equals_central_per_robot(consensus, S):
    """Same theta, history, and what each recording sees (theta, theta_next, cov, updates)."""
    ref_graph, ref, ref_clock = make(consensus, S=1, cov_structure="per_robot", **KW)
    drive(ref_graph, ref_clock, lambda: ref.done)
    graph, m, clock = make(consensus, S=S, learning="robots", **KW)
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished", m.error
    np.testing.assert_array_equal(m.trainer.result().theta, ref.trainer.result().theta)
    assert strip(m.trainer.history) == strip(ref.trainer.history)
    assert len(graph.recorded) == len(ref_graph.recorded) == 4
    for got, want in zip(graph.recorded, ref_graph.recorded):
        assert got[0] == want[0] and got[4] == want[4]
        for a, b in zip(got[1:4], want[1:4]):
            np.testing.assert_array_equal(a, b)


def test_startup_waits_then_names_the_missing_peers(consensus):
    graph, m, clock = make(consensus, **KW)
    graph.missing = ["no controller for robot3"]
    m.tick()
    assert m.status == "waiting"
    clock.t += 6.0
    m.tick()
    assert m.status == "failed" and "startup timeout" in m.error and "robot3" in m.error
    assert "raise startup_timeout" in m.error                # what to do about it
    assert graph.closed == ["failed"]


def test_startup_proceeds_when_the_peers_appear(consensus):
    graph, m, clock = make(consensus, **KW)
    graph.missing = ["x"]
    m.tick()
    clock.t += 1.0
    graph.missing = []
    m.tick()
    assert m.status == "running" and graph.sent == [(1, 0)]


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_a_lost_controller_fails_the_run_after_the_retries(consensus, learning):
    graph, m, clock = make(consensus, learning=learning, max_retries=1, **KW)
    drive(graph, clock, lambda: len(m.trainer.history) >= 1)
    graph.dead = {2}
    drive(graph, clock, lambda: m.done)
    assert m.status == "failed" and graph.closed == ["failed"]
    assert "robot3" in m.error and "giving up" in m.error and "try 2" in m.error
    (b0, a0), (b1, a1) = graph.sent[-2:]
    assert b0 == b1 and (a0, a1) == (0, 1)              # the same batch, tried twice
    levels = [lv for lv, _ in graph.logged]
    assert "warning" in levels and levels[-1] == "error"


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_a_retried_try_gives_the_same_training(consensus, learning):
    graph, m, clock = make(consensus, S=2, learning=learning, **KW)
    graph.fail_once = {(2, 0), (4, 0)}
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished", m.error
    assert (2, 1) in graph.sent and (4, 1) in graph.sent
    assert graph.progress_tries == [1, 2, 1, 2]
    ref = train(consensus, seed=3, cov_structure="per_robot" if learning == "robots" else None,
                **KW)
    np.testing.assert_array_equal(m.trainer.result().theta, ref.theta)
    assert strip(m.trainer.history) == strip(ref.history)


def test_silence_hits_the_batch_timeout_and_is_retried(consensus):
    graph, m, clock = make(consensus, max_retries=1, **KW)
    graph.silent = True
    drive(graph, clock, lambda: m.status == "retrying", steps=10, dt=6.0)
    assert m.phase == "resetting" and "batch_timeout" in graph.logged[-1][1]
    graph.pump()
    assert m.status == "running" and graph.sent == [(1, 0), (1, 1)]
    drive(graph, clock, lambda: m.done, steps=10, dt=6.0)
    assert m.status == "failed" and "batch_timeout = 10.0" in m.error


def test_a_refused_run_batch_is_asked_again(consensus):
    graph, m, clock = make(consensus, **KW)
    graph.refuse_runs = 2
    m.tick()
    graph.pump()
    assert m.phase == "calling" and graph.refuse_runs == 1
    clock.t += RECALL_DELAY / 2
    m.tick()
    graph.pump()
    assert graph.refuse_runs == 1                     # not yet asked again
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished"


def test_gathering_names_the_robot_whose_report_is_missing(consensus):
    graph, m, clock = make(consensus, learning="robots", max_retries=0, **KW)
    graph.dead = {1}
    drive(graph, clock, lambda: m.done, steps=10, dt=6.0)
    assert m.status == "failed" and "no block report from robot2" in m.error
    graph, m, clock = make(consensus, S=2, learning="robots", max_retries=1, **KW)
    drive(graph, clock, lambda: m.phase == "running")          # batch 1 runs
    graph.dead = {2}                                            # robot3 reports no more
    drive(graph, clock, lambda: m.done, steps=1000, dt=0.02)     # report_timeout, not 10 s
    assert clock.t < 100.0 + 15.0
    assert ("no block report from robot3 (shard 0), robot3 (shard 1) within report_timeout"
            in m.error) and "try 2" in m.error


def test_a_refusing_simulator_or_controller_fails_the_run_at_once(consensus):
    graph, m, clock = make(consensus, **KW)
    m.tick()
    m.on_sim_event(0, {"event": "refused", "run": RUN, "batch": 1, "attempt": 0,
                       "reason": "another scenario"})
    assert m.status == "failed" and "another scenario" in m.error
    graph, m, clock = make(consensus, **KW)
    m.tick()
    m.on_refusal("robot2", "fingerprint 1 differs from mine 2")
    assert m.status == "failed" and "robot2 refused" in m.error


def test_foreign_and_stale_trajectories_are_ignored(consensus):
    graph, m, clock = make(consensus, **KW)
    m.tick()
    x = np.zeros((7, consensus.T + 1, consensus.n))
    u = np.zeros((7, consensus.T, consensus.m))
    m.on_trajectory(0, Trajectory(RUN + 1, 1, 0, 0, consensus.T), x, u)     # foreign
    m.on_trajectory(0, Trajectory(RUN, 1, 1, 0, consensus.T), x, u)         # another try
    m.on_trajectory(0, Trajectory(RUN, 0, 0, 0, consensus.T), x, u)         # stale batch
    assert m.ignored == 3 and not m.trainer.history
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished"


def test_deploying_after_training(consensus):
    graph, m, clock = make(consensus, deploy=True, **KW)
    drive(graph, clock, lambda: len(graph.deployments) >= 2)
    assert m.status == "deploying" and not m.done and graph.closed == ["finished"]
    assert graph.deployments[0] == (1, (1, consensus.T + 1, consensus.n))
    assert graph.sent[-1] == (3 + 1 + 2, 0)
    m.interrupt()
    assert m.status == "deploying"                    # a finished run stays finished


def test_interrupt_while_training(consensus):
    graph, m, clock = make(consensus, **KW)
    m.tick()
    m.interrupt()
    assert m.status == "interrupted" and m.done and graph.closed == ["interrupted"]


def test_a_failed_run_on_the_robots_still_records_the_entry_it_completed(consensus):
    graph, m, clock = make(consensus, learning="robots", max_retries=0, **KW)
    drive(graph, clock, lambda: m.phase == "running")           # batch 1 runs
    graph.dead = {0}                                            # robot1 reports no more
    drive(graph, clock, lambda: m.done, steps=1000)
    assert m.status == "failed" and "robot1" in m.error
    assert [r[0] for r in graph.recorded] == [0]                # iteration 0's episode
    assert graph.closed == ["failed"]


def test_an_episode_that_fails_at_close_fails_the_run(consensus):
    """The episodes are written in the background: a failure may surface only at close."""
    graph, m, clock = make(consensus, **KW)

    def close(status):
        graph.closed.append(status)
        if status == "finished":
            raise OSError("disk full")

    graph.close = close
    drive(graph, clock, lambda: m.done)
    assert m.status == "failed" and "closing the run directory" in m.error
    assert "disk full" in m.error
    assert graph.closed == ["finished", "failed"]
    assert any(level == "error" and "disk full" in text for level, text in graph.logged)


@pytest.mark.parametrize("S", [1, 2])
def test_per_robot_weighting_on_the_robots_equals_central(consensus, S):
    """weighting: per_robot: the learner sends each robot its row of w (R, N); the robots'
    blocks end where the central per-robot blocks do, to the bit.
    """
    kw = dict(cov_structure="per_robot", weighting="per_robot", **KW)
    ref = train(consensus, seed=3, **kw)
    graph, m, clock = make(consensus, S=S, learning="robots", **kw)
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished", m.error
    assert m.trainer.update is None and m.trainer.history[1]["ess"] > 0
    np.testing.assert_array_equal(m.trainer.result().theta, ref.theta)
    assert strip(m.trainer.history) == strip(ref.history)


def test_twelve_squad_robots_on_the_robots_train_to_the_bits_of_one_process():
    """issue #18: M = 12 of the squads family with its own settings (per-robot weights, dual
    lam, ESS temperature), learning on the robots across two shards = one process.
    """
    from stl_pi2_ros.scenario.families import generate
    from stl_pi2_ros.scenario.loader import Scenario

    s = Scenario.from_dict(generate("squads", 12))
    kw = dict(iterations=2, samples=6)
    ref = train(s, seed=3, **kw)
    graph, m, clock = make(s, S=2, learning="robots", **kw)
    drive(graph, clock, lambda: m.done)
    assert m.status == "finished", m.error
    np.testing.assert_array_equal(m.trainer.result().theta, ref.theta)
    assert strip(m.trainer.history) == strip(ref.history)


@pytest.mark.parametrize("when", ["before its report", "after its report"])
def test_a_respawned_robot_gets_its_block_back_and_the_bits_stay(consensus, when):
    """learning: robots. A controller restarted mid-run has lost its block; the machine gives
    it back from its copies of the reports, and the run ends as without the crash.
    """
    ref_graph, ref, ref_clock = make(consensus, learning="robots", iterations=4, samples=6)
    drive(ref_graph, ref_clock, lambda: ref.done)
    graph, m, clock = make(consensus, learning="robots", max_retries=3, iterations=4,
                           samples=6)
    if when == "before its report":
        graph.respawn_at[(3, 0)] = 1          # dead before batch 3's gathering
    else:
        graph.fail_once.add((3, 0))           # batch 3's try fails after the gathering,
        graph.respawn_at[(3, 1)] = 1          # and the retry meets the new controller
    drive(graph, clock, lambda: m.done, steps=3000)
    assert m.status == "finished", m.error
    assert m.restores == 1 and graph.restored[0][:2] == (0, 1)
    assert graph.restored[0][2:] == ((2, 1) if when == "before its report" else (3, 2))
    np.testing.assert_array_equal(m.trainer.result().theta, ref.trainer.result().theta)
    assert strip(m.trainer.history) == strip(ref.trainer.history)
    for got, want in zip(graph.recorded, ref_graph.recorded):
        for a, b in zip(got[1:4], want[1:4]):
            np.testing.assert_array_equal(a, b)


def test_a_lost_state_without_reports_is_ignored(consensus):
    graph, m, clock = make(consensus, learning="robots", **KW)
    m.on_lost_state(0, 1)
    assert m.ignored == 1 and not graph.restored
    graph, m, clock = make(consensus, **KW)                  # central: nothing to restore
    m.on_lost_state(0, 1)
    assert m.ignored == 1


def test_a_learner_resumed_with_learning_robots_restores_every_robot(consensus):
    """learning: robots, the learner resumed from a checkpoint (``Trainer.state`` at a
    recording, as ``RunRecorder`` writes it) while every controller starts afresh (a power
    cut): each says it lost its block, gets it back from the checkpointed copies, and the run
    ends with the bits of one that never stopped.
    """
    import json

    ref_graph, ref, ref_clock = make(consensus, learning="robots", iterations=4, samples=6)
    drive(ref_graph, ref_clock, lambda: ref.done)
    graph, m, clock = make(consensus, learning="robots", iterations=4, samples=6)
    saved = []
    real = graph.record

    def record(batch, x, u, entry):
        real(batch, x, u, entry)
        saved.append(m.trainer.state())

    graph.record = record
    drive(graph, clock, lambda: len(saved) >= 3)
    scalars, arrays = saved[2]
    graph, m, clock = make(consensus, learning="robots", max_retries=3, iterations=4, samples=6)
    m.trainer.restore(json.loads(json.dumps(scalars)), arrays)
    drive(graph, clock, lambda: m.done, steps=3000)
    assert m.status == "finished", m.error
    assert m.restores == consensus.R
    np.testing.assert_array_equal(m.trainer.result().theta, ref.trainer.result().theta)
    assert strip(m.trainer.history) == strip(ref.trainer.history)
