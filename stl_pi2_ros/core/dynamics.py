r"""Multi-robot single-integrator dynamics with an optional consensus drift.

.. math:: x_{t+1} = x_t + \Delta t\,(f(x_t) + g(x_t) u_t + w_t), \qquad
          f(x) = -c\,(L \otimes I_2)\,x, \quad g(x) = I, \quad w_t \sim N(0, \Sigma_w)

Symbols
-------
=============  =============  ==============================================================
paper          code           meaning
=============  =============  ==============================================================
``L``          ``laplacian``  graph Laplacian of the consensus protocol, (R, R)
``c``          ``coupling``   consensus gain (0.1 in the paper); 0 gives plain integrators
``f(x)``       ``drift``      ``-c (L kron I_2)``, an (n, n) matrix; unknown to the base law
``w``          ``noise``      velocity-level process noise, std ``sigma_w`` per state
``dt``         ``dt``         seconds per Euler step
=============  =============  ==============================================================

Decision (docs/decisions.md §5): the noise is a velocity disturbance, added inside the bracket, so
each step moves a robot by ``dt * w`` with ``w ~ N(0, sigma_w^2 I)``. The paper's ``Sigma_w = 0.2
I``, "20% of the input bound", is read as a standard deviation of 0.2 m/s (a covariance cannot be a
fraction of a velocity bound); the file key is ``process_noise.std``.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConfigError
from ..kernels.jit import kernel


def laplacian(n_robots: int, graph) -> np.ndarray:
    """Graph Laplacian ``L = D - A`` of an undirected graph.

    Parameters
    ----------
    n_robots : int
    graph : 'complete' | 'none' | list of [i, j] edges (1-based robot numbers)
    """
    A = np.zeros((n_robots, n_robots))
    if graph == "complete":
        A[:] = 1.0
        np.fill_diagonal(A, 0.0)
    elif graph in ("none", None):
        pass
    elif isinstance(graph, (list, tuple)):
        for e in graph:
            if (not isinstance(e, (list, tuple)) or len(e) != 2
                    or not all(isinstance(k, int) and 1 <= k <= n_robots for k in e)
                    or e[0] == e[1]):
                raise ConfigError(
                    f"dynamics.graph edge {e!r} must be a pair of different robot numbers "
                    f"in 1..{n_robots}")
            i, j = e[0] - 1, e[1] - 1
            A[i, j] = A[j, i] = 1.0
    else:
        raise ConfigError(
            f"dynamics.graph = {graph!r}: expected 'complete', 'none' or a list of [i, j] edges")
    return np.diag(A.sum(axis=1)) - A


def drift_matrix(n_robots: int, coupling: float, graph) -> np.ndarray:
    """``-c (L kron I_2)``, shape ``(2R, 2R)``."""
    return -coupling * np.kron(laplacian(n_robots, graph), np.eye(2))


@kernel(error_model="numpy")
def euler_cols(X, U, Wn, dt, F, has_drift, has_noise, out):
    """One Euler step of ``L`` states held as columns: ``out = X + dt (F X + U + Wn)``.

    All arrays ``(n, L)``; ``Wn`` is read only ``if has_noise``. ``out`` must not be ``X``.
    Each column gets the arithmetic of one state alone: the drift is summed over ``j`` in
    order from 0 (the non-zero entries of ``F``), then the input and the noise are added.
    """
    n, L = X.shape
    for e in range(n):
        if has_drift:
            for b in range(L):
                out[e, b] = 0.0
            for j in range(n):
                f = F[e, j]
                # a zero entry adds +-0 to a sum that is never -0 (it starts at +0): skipping
                # it keeps the bits, and a graph of M robots costs O(edges), not O(M^2), per
                # step (only a non-finite state, already lost, would have spread NaN wider)
                if f != 0.0:
                    for b in range(L):
                        out[e, b] += f * X[j, b]
            for b in range(L):
                out[e, b] = out[e, b] + U[e, b]
        else:
            for b in range(L):
                out[e, b] = U[e, b]
        if has_noise:
            for b in range(L):
                out[e, b] = out[e, b] + Wn[e, b]
        for b in range(L):
            out[e, b] = X[e, b] + dt * out[e, b]
