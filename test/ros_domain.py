"""A DDS domain id that no other test process on this machine holds at the same time.

The domain used to be ``100 + pid % 100``: two test processes could draw the same one and see
each other's nodes. Here a process takes the first id whose lock file it can lock exclusively
(``fcntl.flock``) and keeps the lock until it exits, so concurrent runs get distinct domains by
construction; ``STL_PI2_TEST_DOMAIN`` sets the id explicitly.
"""

import atexit
import fcntl
import os
import tempfile

#: Ids tried, in order (Cyclone DDS maps domain d to UDP ports 7400 + 250 d, so stay low).
DOMAINS = range(110, 200)

_held: tuple[int, object] | None = None


def domain_id() -> int:
    """This process's domain id (the same on every call)."""
    global _held
    if "STL_PI2_TEST_DOMAIN" in os.environ:
        return int(os.environ["STL_PI2_TEST_DOMAIN"])
    if _held is None:
        folder = os.path.join(tempfile.gettempdir(), "stl_pi2_ros-test-domains")
        os.makedirs(folder, exist_ok=True)
        for d in DOMAINS:
            f = open(os.path.join(folder, f"{d}.lock"), "w")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            _held = (d, f)                 # the open file keeps the lock for our lifetime
            atexit.register(f.close)
            break
        else:
            raise RuntimeError(f"every test DDS domain in {DOMAINS} is held by another process")
    return _held[0]
