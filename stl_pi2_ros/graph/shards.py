"""Parallel shards of a batch: the ``B`` rollouts split across ``S`` simulators.

Shard ``k`` (0-based) simulates the contiguous rows ``lo_k..hi_k-1`` of the batch; the sizes
differ by at most one, the first shards take the extra rows, and a shard may be empty (a
batch of one rollout runs on shard 0 alone). Every row's noise comes from its own stream
(``runner.rows_noise``), so the assembled batch does not depend on ``S``. The mean row is the
last row, so it is on the last non-empty shard.

``ShardAssembly`` collects the pieces ``x (hi-lo, T+1, n)``, ``u (hi-lo, T, m)`` of one try and
puts them back in row order; it is plain Python, tested without ROS.
"""

from __future__ import annotations

import numpy as np


def split_rows(B: int, S: int) -> list[tuple[int, int]]:
    """Return the row range ``(lo, hi)`` of each of ``S`` shards of ``B`` rows (hi - lo >= 0)."""
    if B < 1 or S < 1:
        raise ValueError(f"split of B = {B} rows across S = {S} shards: expected both >= 1")
    q, r = divmod(B, S)
    bounds, lo = [], 0
    for k in range(S):
        hi = lo + q + (1 if k < r else 0)
        bounds.append((lo, hi))
        lo = hi
    return bounds


def shard_prefix(k: int, S: int) -> str:
    """Topic prefix of shard ``k`` of ``S``: ``''`` for a single shard, else ``/shard_k``."""
    return "" if S == 1 else f"/shard_{k}"


class ShardAssembly:
    """The pieces of one batch try, by shard, until every non-empty shard has delivered.

    Parameters
    ----------
    bounds : list of (lo, hi)
        ``split_rows(B, S)``.
    """

    def __init__(self, bounds: list[tuple[int, int]]):
        self.bounds = list(bounds)
        self.B = self.bounds[-1][1]
        self.expected = {k for k, (lo, hi) in enumerate(self.bounds) if hi > lo}
        self._pieces: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def missing(self) -> list[int]:
        """Shards whose piece has not arrived, in order."""
        return sorted(self.expected - set(self._pieces))

    @property
    def complete(self) -> bool:
        return not self.missing

    def offer(self, shard: int, lo: int, x: np.ndarray, u: np.ndarray) -> str:
        """Offer shard ``shard``'s piece starting at row ``lo``.

        Returns ``'accepted'``, ``'complete'`` (the last missing piece), ``'duplicate'`` or
        ``'malformed'`` (not an expected shard, or rows or shapes that do not fit its range).
        """
        if shard not in self.expected:
            return "malformed"
        want_lo, hi = self.bounds[shard]
        if lo != want_lo or x.shape[0] != hi - lo or u.shape[0] != hi - lo:
            return "malformed"
        if shard in self._pieces:
            return "duplicate"
        self._pieces[shard] = (x, u)
        return "complete" if self.complete else "accepted"

    def assemble(self) -> tuple[np.ndarray, np.ndarray]:
        """``x (B, T+1, n)`` and ``u (B, T, m)`` in row order (a copy)."""
        if not self.complete:
            raise RuntimeError(f"shards {self.missing} have not delivered")
        parts = [self._pieces[k] for k in sorted(self._pieces)]
        if len(parts) == 1:
            return np.ascontiguousarray(parts[0][0]), np.ascontiguousarray(parts[0][1])
        return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts]))


def robot_groups(robots, per_process: int) -> list[list[str]]:
    """The robots cut into consecutive groups of ``per_process`` (the last may be smaller):
    the controllers that share one process and one executor (``robots_per_process``).
    """
    robots = list(robots)
    if isinstance(per_process, bool) or not isinstance(per_process, int) or per_process < 1:
        raise ValueError(f"robots_per_process = {per_process!r}: expected an integer >= 1")
    return [robots[i:i + per_process] for i in range(0, len(robots), per_process)]
