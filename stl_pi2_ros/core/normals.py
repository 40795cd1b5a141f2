"""The next iteration's standard normals, drawn ahead in a background thread.

numpy's normals are the largest part of a PI^2 step (600,000 per iteration at the paper's
sizes, 7-10 ms on one core), and they cannot be drawn in parallel without changing the random
stream: the ziggurat consumes a variable number of raw draws per normal, so the second half of
a stream has no known offset. What does not depend on the iteration can be drawn early,
though: the normals of ``ask`` ``k+1`` depend only on the generator's state after ``ask`` ``k``.
``Prefetch`` draws them from a *copy* of each generator while the rollouts, the scoring and
the update run (numpy releases the GIL while it fills an array, the kernels release it too),
and hands them over only if nothing else touched the generator meanwhile and the shape is the
one asked for; then the generator is moved to where the copy ended. Otherwise the draw is
thrown away and the generator, never touched, draws as it would have. Either way the numbers
are exactly those of ``rng.standard_normal(out=z)`` in the calling thread.

One prefetch thread per ``PI2`` (the blocks of ``cov_structure: per_robot`` are drawn one
after another in it), on when ``PI2.prefetch(True)`` was called. The learner node turns it on
(it idles while the graph runs a batch); ``runner.run`` leaves it off unless asked
(``prefetch=True``): on two cores the one-process rollouts keep both busy, and the draw only
moves into their time (measured in docs/performance.md).
"""

from __future__ import annotations

import threading
from typing import Sequence

import numpy as np


def _same(a, b) -> bool:
    """Equality of two bit-generator states (dicts that may hold numpy arrays: MT19937,
    Philox and SFC64 keep theirs in arrays).
    """
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)
                and a.dtype == b.dtype and np.array_equal(a, b))
    return type(a) is type(b) and a == b


def _copy(rng: np.random.Generator) -> np.random.Generator:
    bg = type(rng.bit_generator)()
    bg.state = rng.bit_generator.state
    return np.random.Generator(bg)


class Prefetch:
    """Standard normals of the given shapes, one array per generator, drawn in a thread.

    Parameters
    ----------
    rngs : sequence of numpy.random.Generator
        The generators that will be asked next, in the order they will be asked.
    shapes : sequence of tuples
        The shape each will be asked for.
    out : sequence of arrays, optional
        Where to draw them (C-contiguous, of those shapes); new arrays by default.
    """

    def __init__(self, rngs: Sequence[np.random.Generator], shapes: Sequence[tuple],
                 out: Sequence[np.ndarray] | None = None):
        self.rngs = list(rngs)
        self.shapes = [tuple(s) for s in shapes]
        self.states = [r.bit_generator.state for r in self.rngs]
        self.copies = [_copy(r) for r in self.rngs]
        self.z = [np.empty(s) for s in self.shapes] if out is None else list(out)
        if [z.shape for z in self.z] != self.shapes:
            raise ValueError(f"out has shapes {[z.shape for z in self.z]}, expected {self.shapes}")
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._draw, name="pi2-normals", daemon=True)
        self.thread.start()

    def _draw(self) -> None:
        try:
            for gen, z in zip(self.copies, self.z):
                gen.standard_normal(out=z)
        except BaseException as e:  # noqa: BLE001 - the caller draws afresh instead
            self.error = e

    def take(self, i: int, rng: np.random.Generator, shape: tuple) -> np.ndarray | None:
        """The normals for generator ``i`` if they are what ``rng.standard_normal(shape)``
        would give now; ``rng`` is then advanced past them. None otherwise (``rng`` untouched).
        """
        self.thread.join()
        if (self.error is not None or rng is not self.rngs[i] or tuple(shape) != self.shapes[i]
                or not _same(rng.bit_generator.state, self.states[i])):
            return None
        rng.bit_generator.state = self.copies[i].bit_generator.state
        return self.z[i]

    def join(self) -> None:
        self.thread.join()
