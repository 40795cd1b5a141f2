"""The lockstep rules without ROS: barrier, controller state, watchdog, bookkeeping, and the
whole lockstep through encoded messages equal to the rollout.
"""

import dataclasses
import math

import numpy as np
import pytest

from stl_pi2_ros import load_scenario
from stl_pi2_ros.core.control_laws import LAW_PPC
from stl_pi2_ros.graph.lockstep import BatchBook, ControllerState, StepBarrier, Watchdog
from stl_pi2_ros.graph.protocol import (Command, Feedforward, State, Trajectory, decode, encode)
from stl_pi2_ros.training.runner import Batch, batch_noise

ROBOTS = ("robot1", "robot2", "robot3")


def cmd(run=7, batch=1, step=0, robot=0, epoch=1):
    return Command(run=run, batch=batch, epoch=epoch, step=step, robot=robot)


# ----- StepBarrier ---------------------------------------------------------------------------
def command(r, value, B=3):
    return np.full((B, 2), float(value)) + np.arange(B)[:, None] * 0.1


def test_barrier_completes_when_every_robot_answered_and_assembles_in_robot_order():
    b = StepBarrier(ROBOTS)
    b.start(run=7, batch=1, epoch=1, B=3)
    assert b.missing == ROBOTS
    assert b.offer(2, cmd(robot=2), command(2, 30)) == "accepted"
    assert b.missing == ("robot1", "robot2")
    assert b.offer(0, cmd(robot=0), command(0, 10)) == "accepted"
    assert b.missing == ("robot2",)
    with pytest.raises(RuntimeError, match="robot2"):
        b.assemble()
    assert b.offer(1, cmd(robot=1), command(1, 20)) == "complete"
    assert b.missing == ()
    u = b.assemble()
    expected = np.concatenate([command(0, 10), command(1, 20), command(2, 30)], axis=1)
    assert np.array_equal(u, expected)
    assert sum(b.counts.values()) == 0


def test_barrier_drops_duplicate_stale_foreign_unexpected_and_malformed():
    b = StepBarrier(ROBOTS)
    assert b.offer(0, cmd(robot=0), command(0, 1)) == "foreign"          # nothing started yet
    b.start(run=7, batch=2, epoch=3, B=3)
    b.offer(0, cmd(batch=2, robot=0, epoch=3), command(0, 10))
    b.advance()                                                        # now step 1
    b.offer(0, cmd(batch=2, step=1, robot=0, epoch=3), command(0, 11))
    verdicts = [
        b.offer(0, cmd(batch=2, step=1, robot=0, epoch=3), command(0, 666)),     # robot1 again
        b.offer(1, cmd(batch=2, step=0, robot=1, epoch=3), command(1, 666)),     # earlier step
        b.offer(1, cmd(batch=2, step=1, robot=1, epoch=2), command(1, 666)),     # earlier epoch
        b.offer(1, cmd(batch=1, step=1, robot=1, epoch=3), command(1, 666)),     # earlier batch
        b.offer(1, cmd(run=8, batch=2, step=1, robot=1, epoch=3), command(1, 666)),  # other run
        b.offer(1, cmd(batch=2, step=2, robot=1, epoch=3), command(1, 666)),     # a later step
        b.offer(1, cmd(batch=3, step=0, robot=1, epoch=3), command(1, 666)),     # a later batch
        b.offer(1, cmd(batch=2, step=1, robot=2, epoch=3), command(1, 666)),     # says robot 3
        b.offer(1, cmd(batch=2, step=1, robot=1, epoch=3), command(1, 666, B=4)),  # wrong B
    ]
    assert verdicts == ["duplicate", "stale", "stale", "stale", "foreign", "unexpected",
                        "unexpected", "malformed", "malformed"]
    assert b.counts == {"stale": 3, "duplicate": 1, "foreign": 2, "unexpected": 2,
                        "malformed": 2}
    assert b.missing == ("robot2", "robot3")                      # none of them was taken
    assert np.all(b.u[:, :2] == command(0, 11))                   # nor mixed in
    assert b.offer(1, cmd(batch=2, step=1, robot=1, epoch=3), command(1, 21)) == "accepted"
    assert b.offer(2, cmd(batch=2, step=1, robot=2, epoch=3), command(2, 31)) == "complete"
    assert np.array_equal(b.assemble()[:, 2:4], command(1, 21))
    b.stop()
    assert b.offer(2, cmd(batch=2, step=1, robot=2, epoch=3), command(2, 1)) == "stale"


def test_barrier_rejects_a_robot_index_out_of_range():
    b = StepBarrier(ROBOTS)
    b.start(1, 1, 1, 2)
    with pytest.raises(IndexError):
        b.offer(3, cmd(run=1), np.zeros((2, 2)))


# ----- ControllerState -----------------------------------------------------------------------
def state(run=7, batch=1, step=0, epoch=1, B=3, value=0.0):
    return State(run, batch, epoch, step, 0.01 * step), np.full((B, 6), value)


def ff(run=7, batch=1, law=LAW_PPC, gain=1.0):
    return Feedforward(run, batch, 0, 0, law, gain, 0), object()


def test_controller_buffers_a_state_that_arrives_before_its_feedforward():
    c = ControllerState(T=10)
    hs, x = state(value=1.0)
    assert c.offer_state(hs, x) == "pending"
    x[:] = -5.0                                        # the message buffer is reused
    hf, payload = ff(law=2, gain=0.5)
    got = c.set_feedforward(hf, payload, size=3)
    assert got is not None and got.header == hs and np.all(got.x == 1.0)
    assert c.feedforward is payload and c.law == 2 and c.gain == 0.5
    assert c.offer_state(hs, x) == "duplicate"         # it was answered
    assert c.pending is None


def test_controller_keeps_a_pending_state_of_a_new_run_until_its_feedforward():
    c = ControllerState(T=10)
    c.set_feedforward(*ff(run=7, batch=5), size=3)
    hs, x = state(run=8, batch=1)                      # a restarted learner's first state
    assert c.offer_state(hs, x) == "pending"
    assert c.set_feedforward(*ff(run=8, batch=1), size=3).header == hs
    assert sum(c.counts.values()) == 0


def test_controller_drops_stale_duplicate_foreign_and_malformed_states():
    c = ControllerState(T=10)
    c.set_feedforward(*ff(batch=2), size=3)
    assert c.offer_state(*state(batch=2, step=0)) == "ready"
    assert c.offer_state(*state(batch=2, step=1)) == "ready"
    assert c.offer_state(*state(batch=2, step=1)) == "duplicate"
    assert c.offer_state(*state(batch=2, step=0)) == "stale"
    assert c.offer_state(*state(batch=1, step=5)) == "stale"
    assert c.offer_state(*state(batch=2, step=10)) == "malformed"       # step >= T
    assert c.offer_state(*state(batch=2, step=2, B=4)) == "malformed"   # B differs
    # another run: held (it might be a restarted learner) until the live run shows it is not
    assert c.offer_state(*state(run=99, batch=2, step=2)) == "pending"
    assert c.offer_state(*state(batch=2, step=2)) == "ready"
    assert c.pending is None
    # a retry of the batch: new epoch, step 0 again
    assert c.offer_state(*state(batch=2, step=0, epoch=2)) == "ready"
    assert c.offer_state(*state(batch=2, step=3, epoch=1)) == "stale"   # the aborted try
    assert c.counts == {"stale": 3, "duplicate": 1, "foreign": 1, "unexpected": 0,
                        "malformed": 2}


def test_controller_ignores_an_older_feedforward_and_replaces_older_pending_states():
    c = ControllerState(T=10)
    c.set_feedforward(*ff(batch=3), size=3)
    hf_old, old = ff(batch=2)
    assert c.set_feedforward(hf_old, old, size=3) is None
    assert c.ff_key == (7, 3) and c.feedforward is not old and c.counts["stale"] == 1
    # two states of batch 4 before its feedforward: the older one is replaced (stale)
    assert c.offer_state(*state(batch=4, step=0)) == "pending"
    assert c.offer_state(*state(batch=4, step=0, epoch=2)) == "pending"
    assert c.offer_state(*state(batch=4, step=0)) == "stale"        # older than the held one
    got = c.set_feedforward(*ff(batch=4), size=3)
    assert got.header.epoch == 2 and c.counts["stale"] == 3


def test_controller_follows_a_learner_restarted_with_the_same_run_id():
    from stl_pi2_ros.graph.lockstep import RunSessions

    c, sessions = ControllerState(T=10), RunSessions()
    assert not sessions.seen({"run": 7, "session": 11})
    c.set_feedforward(*ff(run=7, batch=30), size=3)
    assert c.offer_state(*state(run=7, batch=30, step=9, epoch=40)) == "ready"
    # a replayed (or late) feedforward of batch 1 does not move the controller back
    assert c.set_feedforward(*ff(run=7, batch=1), size=3) is None
    assert c.ff_key == (7, 30) and c.counts["stale"] == 1
    # replays of the announcement, and garbage, are not a restart
    for a in ({"run": 7, "session": 11}, {"run": 7}, {"run": 7, "session": "x"}, [7], None,
              {"run": 7.0, "session": 12}):
        assert not sessions.seen(a)
    # the learner restarts with the fixed run id 7: a new session; the run is forgotten
    assert sessions.seen({"run": 7, "session": 12})
    c.restart_run(7)
    hs, x = state(run=7, batch=1, step=0, epoch=41)
    assert c.offer_state(hs, x) == "pending"        # before its feedforward: held
    got = c.set_feedforward(*ff(run=7, batch=1), size=3)
    assert got is not None and got.header == hs
    assert c.offer_state(hs, x) == "duplicate"
    # a batch older than the held one is stale
    c.set_feedforward(*ff(run=7, batch=3), size=3)
    assert c.set_feedforward(*ff(run=7, batch=2), size=3) is None and c.ff_key == (7, 3)
    c.restart_run(8)                                 # another run: nothing forgotten
    assert c.ff_key == (7, 3)


def test_controller_drops_a_pending_state_that_its_feedforward_shows_foreign():
    c = ControllerState(T=10)
    assert c.offer_state(*state(run=5)) == "pending"
    assert c.set_feedforward(*ff(run=7), size=3) is None
    assert c.pending is None and c.counts["foreign"] == 1


# ----- Watchdog ------------------------------------------------------------------------------
def test_watchdog_on_an_injected_clock():
    now = [100.0]
    w = Watchdog(1.0, clock=lambda: now[0])
    assert not w.armed and not w.expired() and w.remaining() == math.inf
    w.arm()
    now[0] = 100.999
    assert not w.expired() and w.remaining() == pytest.approx(0.001)
    now[0] = 101.0
    assert w.expired() and w.remaining() == 0.0
    w.kick()
    now[0] = 101.5
    assert not w.expired()
    w.timeout = 0.25
    w.kick()
    now[0] = 101.76
    assert w.expired()
    w.disarm()
    assert not w.expired()


# ----- BatchBook -----------------------------------------------------------------------------
def test_batch_book_counts_retries_and_matches_the_current_try():
    book = BatchBook(run=42, max_retries=2)
    book.begin(batch=3, size=9)
    T = 100
    assert book.identity() == (42, 3, 0) and book.tries == 1
    assert book.expects(Trajectory(42, 3, 0, 0, T), T)
    assert book.expects(Trajectory(42, 3, 0, 5, T), T)          # another shard's rows
    for bad in (Trajectory(41, 3, 0, 0, T), Trajectory(42, 2, 0, 0, T),
                Trajectory(42, 3, 0, 0, T - 1), Trajectory(42, 3, 1, 0, T)):
        assert not book.expects(bad, T)
    assert book.fail("step timeout: robot3") is True
    assert book.identity() == (42, 3, 1)
    assert not book.expects(Trajectory(42, 3, 0, 0, T), T)     # the first try's, too late
    assert book.expects(Trajectory(42, 3, 1, 0, T), T)
    assert book.matches_event({"run": 42, "batch": 3, "attempt": 1, "event": "timeout"})
    assert not book.matches_event({"run": 42, "batch": 3, "attempt": 0})
    assert not book.matches_event({"run": 42, "batch": 3})
    assert not book.matches_event({"run": "x", "batch": 3, "attempt": 1})
    assert book.fail("again") is True and book.tries == 3
    assert book.fail("and again") is False and book.tries == 3
    assert "try 1: step timeout: robot3" in book.summary() and "try 3: and again" in \
        book.summary()
    book.begin(batch=4, size=9)
    assert book.identity() == (42, 4, 0) and book.failures == []


def test_batch_book_without_retries():
    book = BatchBook(run=1, max_retries=0)
    book.begin(1, 2)
    assert book.fail("x") is False
    with pytest.raises(ValueError):
        BatchBook(run=1, max_retries=-1)


# ----- the whole lockstep, without ROS ---------------------------------------------------------
@pytest.mark.parametrize("name", ["consensus.yaml", "navigation_noisy.yaml"])
def test_lockstep_through_the_protocol_equals_the_rollout(config_dir, name):
    """Messages encoded and decoded, a barrier, one ControllerState per robot, the kernels:
    the bits of ``Model.rollout``, also with stray messages thrown in.
    """
    s = load_scenario(config_dir / name)
    m, T, n, R = s.model, s.T, s.n, s.R
    rng = np.random.default_rng(1)
    B = 4
    batch = Batch(index=2, theta=rng.normal(0, 0.02, (B, T, n)), n_samples=B - 1, lam=1.0)
    kff = batch.kff
    noise = batch_noise(s, 5, batch)
    ref_x, ref_u = m.rollout(kff, noise, LAW_PPC, 1.0)

    def through(header, payload):
        dims, flat, offset = encode(header, payload)
        return decode(type(header), flat.copy(), offset, dims)

    run, epoch = 1234, 1
    ctrl = [ControllerState(T) for _ in range(R)]
    barrier = StepBarrier(s.robots)
    barrier.start(run, 2, epoch, B)
    x = np.broadcast_to(m.x0, (B, n)).copy()
    xs, us = [x], []
    for t in range(T):
        hs, xv = through(State(run, 2, epoch, t, t * s.dt), x)
        for r in range(R):
            if t == 0:      # the state first, then the feedforward: answered from the buffer
                assert ctrl[r].offer_state(hs, xv) == "pending"
                full = np.zeros((T, B, n))
                full[:, :, 2 * r:2 * r + 2] = kff[:, :, 2 * r:2 * r + 2].transpose(1, 0, 2)
                hf, _ = through(Feedforward(run, 2, r, 0, LAW_PPC, 1.0, 0),
                                kff[:, :, 2 * r:2 * r + 2])
                answer = ctrl[r].set_feedforward(hf, full, B)
                hx, xx = answer.header, answer.x
            else:
                assert ctrl[r].offer_state(hs, xv) == "ready"
                hx, xx = hs, xv
            c = ctrl[r]
            u_r = m.commands(xx, hx.step, c.feedforward[hx.step], c.law, c.gain,
                             robots=(r, r + 1))
            hc, uc = through(Command(hx.run, hx.batch, hx.epoch, hx.step, r), u_r)
            if t == 7 and r == 0:   # a stray copy with other values, and a foreign one
                assert barrier.offer(r, dataclasses.replace(hc, run=1), uc * 0 + 9) == "foreign"
            verdict = barrier.offer(r, hc, uc)
            assert verdict == ("complete" if r == R - 1 else "accepted")
            if t == 7 and r == 0:
                assert barrier.offer(r, hc, uc * 0 + 9) == "duplicate"
        u = barrier.assemble()
        x = m.integrate(x, u, None if noise is None else noise[:, t])
        barrier.advance()
        xs.append(x)
        us.append(u)
    assert np.array_equal(np.stack(xs, axis=1), ref_x)
    assert np.array_equal(np.stack(us, axis=1), ref_u)
