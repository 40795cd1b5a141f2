"""Deferral of SIGINT/SIGTERM (``stl_pi2_ros.signals``), in this process.

The signals are sent by ``os.kill`` from another thread, as a terminal or ``ros2 launch`` sends
them to the process: the kernel may hand them to any thread that does not block them, which is
what made a ``pthread_sigmask`` deferral leak (CI, 2026-12-17: a step cut in two).
"""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from stl_pi2_ros import signals
from stl_pi2_ros.signals import (deferred_signals, install_deferrable_sigint,
                                 install_sigterm_handler)


@pytest.fixture
def handlers():
    """Restore the process's handlers and the module's state after the test."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    chained = dict(signals._chained)
    yield
    for s, h in saved.items():
        signal.signal(s, h)
    signals._chained.clear()
    signals._chained.update(chained)
    signals._pending.clear()
    signals._depth = 0


def kill_from_another_thread(signum: int) -> None:
    t = threading.Thread(target=os.kill, args=(os.getpid(), signum))
    t.start()
    t.join()


def let_handlers_run(seconds: float = 0.2) -> None:
    """Python runs a pending handler between bytecodes of the main thread."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.01)


def test_sigint_from_another_thread_is_held_until_the_block_ends(handlers):
    install_sigterm_handler()
    reached_end_of_block = False
    with pytest.raises(KeyboardInterrupt):
        with deferred_signals():
            kill_from_another_thread(signal.SIGINT)
            let_handlers_run()
            reached_end_of_block = True
    assert reached_end_of_block


def test_sigterm_is_held_then_exits_with_143(handlers):
    install_sigterm_handler()
    reached_end_of_block = False
    with pytest.raises(SystemExit) as e:
        with deferred_signals():
            kill_from_another_thread(signal.SIGTERM)
            let_handlers_run()
            reached_end_of_block = True
    assert e.value.code == 143 and reached_end_of_block


def test_outside_a_block_the_signal_acts_at_once(handlers):
    install_sigterm_handler()
    with pytest.raises(KeyboardInterrupt):
        kill_from_another_thread(signal.SIGINT)
        let_handlers_run(2.0)
        pytest.fail("SIGINT was not delivered")


def test_nested_blocks_deliver_at_the_outermost_end(handlers):
    install_sigterm_handler()
    inner_done = False
    with pytest.raises(KeyboardInterrupt):
        with deferred_signals():
            with deferred_signals():
                kill_from_another_thread(signal.SIGINT)
                let_handlers_run()
            inner_done = True
            let_handlers_run()
    assert inner_done


def test_first_signal_wins_and_the_rest_are_dropped(handlers):
    install_sigterm_handler()
    with pytest.raises(SystemExit):
        with deferred_signals():
            kill_from_another_thread(signal.SIGTERM)
            let_handlers_run(0.1)
            kill_from_another_thread(signal.SIGINT)
            kill_from_another_thread(signal.SIGTERM)
            let_handlers_run(0.1)
            assert signals._pending == [signal.SIGTERM, signal.SIGINT, signal.SIGTERM]
    assert signals._pending == []
    let_handlers_run(0.1)                      # nothing left to raise


def test_a_custom_sigint_handler_keeps_working_and_is_deferred(handlers):
    calls = []
    signal.signal(signal.SIGINT, lambda s, f: calls.append(s))
    assert install_deferrable_sigint()
    with deferred_signals():
        kill_from_another_thread(signal.SIGINT)
        let_handlers_run()
        assert calls == []
    assert calls == [signal.SIGINT]
    kill_from_another_thread(signal.SIGINT)
    let_handlers_run()
    assert calls == [signal.SIGINT, signal.SIGINT]


def test_ignored_sigint_stays_ignored(handlers):
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    assert not install_deferrable_sigint()
    install_sigterm_handler()
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_install_is_idempotent(handlers):
    install_sigterm_handler()
    first = dict(signals._chained)
    assert install_sigterm_handler() is signals._handler
    assert signals._chained == first            # never chained to itself
    with pytest.raises(KeyboardInterrupt):
        kill_from_another_thread(signal.SIGINT)
        let_handlers_run(2.0)


def test_in_another_thread_nothing_is_touched(handlers):
    install_sigterm_handler()
    seen = {}

    def work():
        with deferred_signals():
            seen["depth"] = signals._depth
        seen["install"] = install_sigterm_handler()

    t = threading.Thread(target=work)
    t.start()
    t.join()
    assert seen == {"depth": 0, "install": None}


def test_without_installed_handlers_the_mask_still_holds_a_self_sent_signal(handlers):
    signal.signal(signal.SIGINT, signal.default_int_handler)
    hit = False
    with pytest.raises(KeyboardInterrupt):
        with deferred_signals():
            signal.pthread_sigmask(signal.SIG_BLOCK, set())     # mask in force
            assert signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, set())
            signal.raise_signal(signal.SIGINT)                  # to this thread: held
            hit = True
    assert hit


def test_nothing_stale_is_delivered_by_a_later_block(handlers):
    install_sigterm_handler()
    signals._pending.append(signal.SIGINT)          # left behind by an interrupted exit
    with deferred_signals():
        pass                                         # no KeyboardInterrupt from the past
    assert signals._pending == []
    signals._pending.append(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):           # a signal delivered at once clears it
        kill_from_another_thread(signal.SIGINT)
        let_handlers_run(2.0)
    assert signals._pending == []
