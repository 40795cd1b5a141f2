"""Signal handling of the command line, the nodes and any long-running main thread.

``install_sigterm_handler`` makes SIGTERM raise ``SystemExit`` so that ``finally`` blocks run
(the run directory is closed as "interrupted", the open episode file is finished), and makes
SIGINT deferrable. ``deferred_signals`` holds SIGINT and SIGTERM back while a unit of work that
must not be cut (one step of an episode file) is written; a signal that arrives meanwhile is
delivered when the unit is done.

Why the deferral is done by Python-level handlers and not by ``pthread_sigmask``: a mask is per
thread, and a process-directed signal goes to any thread that does not block it. Every process
here has other threads (OpenBLAS's and numba's pools, the DDS threads of a node), so with the
main thread masked the kernel hands the signal to one of them; Python's C handler then flags it
and the main thread raises ``KeyboardInterrupt`` mid-step anyway. Python runs signal handlers
only in the main thread, so a handler that consults a counter of the main thread's deferrals
holds the signal back whichever thread the kernel chose. The mask remains only as the fallback
when the handlers were not installed.

Nodes call :func:`install_deferrable_sigint` *before* ``rclpy.init``: rclpy installs its own
C-level handlers and chains to the ones it finds, and a later ``signal.signal`` would replace
rclpy's. SIGTERM stays rclpy's there (it shuts the context down and nodes leave their spin).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any, Iterator

_depth = 0                      # nesting of deferred_signals() in the main thread
_pending: list[int] = []        # signals that arrived while _depth > 0, in order
_chained: dict[int, Any] = {}   # signum -> what _handler delivers to when not deferring


def _sigterm_to_exit(signum, frame):  # noqa: ARG001
    raise SystemExit(128 + signal.SIGTERM)


def _handler(signum, frame):
    if _depth:
        _pending.append(signum)
        return
    # delivered at once: what a block's exit had not yet delivered is moot (the process is
    # being told to stop either way) and must not linger for an unrelated later block
    _pending.clear()
    _chained[signum](signum, frame)


def _in_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _wrap(signum: int, deliver: Any) -> None:
    """Route ``signum`` through :func:`_handler`, which delivers to ``deliver``."""
    _chained[signum] = deliver
    signal.signal(signum, _handler)


def install_deferrable_sigint() -> bool:
    """Make SIGINT deferrable by :func:`deferred_signals`, its handler otherwise unchanged.

    Must be called from the main thread (a no-op elsewhere). Idempotent. A SIGINT that is
    ignored (``SIG_IGN``) or left to the system (``SIG_DFL``) is left so.

    Returns
    -------
    Whether SIGINT is now deferrable.
    """
    if not _in_main_thread():
        return False
    current = signal.getsignal(signal.SIGINT)
    if current is _handler:
        return True
    if not callable(current):
        return False
    _wrap(signal.SIGINT, current)
    return True


def install_sigterm_handler() -> Any:
    """Make SIGTERM raise ``SystemExit(143)`` so ``finally`` blocks run; both signals deferrable.

    Must be called from the main thread (a no-op elsewhere). Idempotent.

    Returns
    -------
    previous SIGTERM handler, or None when not in the main thread.
    """
    if not _in_main_thread():
        return None
    previous = signal.getsignal(signal.SIGTERM)
    install_deferrable_sigint()
    if previous is not _handler:
        _wrap(signal.SIGTERM, _sigterm_to_exit)
    return previous


def _deferrable() -> tuple[int, ...]:
    return tuple(s for s in (signal.SIGINT, signal.SIGTERM) if signal.getsignal(s) is _handler)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back for the duration; pending ones are delivered on exit.

    In a thread other than the main one this does nothing: Python raises signal exceptions only
    in the main thread, so nothing can cut such a thread's work. Signals whose handler was not
    installed by :func:`install_sigterm_handler` or :func:`install_deferrable_sigint` are
    blocked by ``pthread_sigmask`` instead, which holds only when the process has no other
    thread that could receive them.
    """
    global _depth
    if not _in_main_thread():
        yield
        return
    masked = {signal.SIGINT, signal.SIGTERM} - set(_deferrable())
    mask = getattr(signal, "pthread_sigmask", None)
    if _depth == 0:
        _pending.clear()                     # nothing from before this block is delivered by it
    _depth += 1                              # first: a signal from here on is held
    old = None
    try:
        if masked and mask is not None:
            old = mask(signal.SIG_BLOCK, masked)
        yield
    finally:
        if old is not None:                  # first: whatever is raised below, no mask stays
            mask(signal.SIG_SETMASK, old)
        _depth -= 1
        if _depth == 0 and _pending:
            # each signal once, in order of arrival; after one that raises, the rest are
            # dropped (both ask the process to stop, and it is stopping)
            arrived = list(dict.fromkeys(_pending))
            _pending.clear()
            for signum in arrived:
                _chained[signum](signum, None)
