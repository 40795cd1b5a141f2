"""Signal handling of the command line (and of any long-running main thread).

``install_sigterm_handler`` makes SIGTERM raise ``SystemExit`` so that ``finally`` blocks run
(the run directory is closed as "interrupted", the open episode file is finished);
``deferred_signals`` holds SIGINT and SIGTERM back while a unit of work that must not be cut
(one step of an episode file) is written.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Any, Iterator


def _sigterm_to_exit(signum, frame):  # noqa: ARG001
    raise SystemExit(128 + signal.SIGTERM)


def install_sigterm_handler() -> Any:
    """Make SIGTERM raise ``SystemExit(143)`` so ``finally`` blocks run.

    Must be called from the main thread (a no-op elsewhere).  Idempotent.

    Returns
    -------
    previous handler, or None when not in the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _sigterm_to_exit)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Block SIGINT/SIGTERM in this thread; pending ones fire on exit."""
    mask = getattr(signal, "pthread_sigmask", None)
    if mask is None:  # pragma: no cover - non-POSIX
        yield
        return
    old = mask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        mask(signal.SIG_SETMASK, old)
