"""Laplacian, drift and the Euler step."""

import numpy as np
import pytest

from stl_pi2_ros.core.dynamics import drift_matrix, euler_cols, laplacian
from stl_pi2_ros.errors import ConfigError


def test_complete_graph_laplacian_is_the_papers():
    np.testing.assert_array_equal(laplacian(3, "complete"),
                                  [[2, -1, -1], [-1, 2, -1], [-1, -1, 2]])


def test_edge_list_and_none():
    np.testing.assert_array_equal(laplacian(3, [[1, 2], [2, 3]]), [
                                  [1, -1, 0], [-1, 2, -1], [0, -1, 1]])
    np.testing.assert_array_equal(laplacian(2, "none"), np.zeros((2, 2)))


@pytest.mark.parametrize("graph", [[[1, 1]], [[0, 2]], [[1, 4]], "ring", [[1, 2, 3]]])
def test_bad_graphs(graph):
    with pytest.raises(ConfigError, match="graph"):
        laplacian(3, graph)


def test_drift_is_minus_c_L_kron_I2_and_euler_step():
    F = drift_matrix(3, 0.1, "complete")
    x = np.array([3.0, 0.8, 2.0, 0.8, 1.2, 0.7])
    # robot 1: -0.1 * (2 p1 - p2 - p3)
    np.testing.assert_allclose((F @ x)[:2], -0.1 * (2 * x[:2] - x[2:4] - x[4:]))
    u = np.linspace(-1, 1, 6)
    w = np.full(6, 0.5)
    # states as columns: two copies of the same state, the second with u and w reversed
    X = np.stack([x, x], axis=1)
    U = np.stack([u, u[::-1]], axis=1)
    Wn = np.stack([w, -w], axis=1)
    out = np.empty((6, 2))
    euler_cols(X, U, Wn, 0.01, F, True, True, out)
    np.testing.assert_allclose(out[:, 0], x + 0.01 * (F @ x + u + w), rtol=0, atol=1e-15)
    np.testing.assert_allclose(out[:, 1], x + 0.01 * (F @ x + u[::-1] - w), rtol=0, atol=1e-15)
    euler_cols(X, U, np.empty((0, 0)), 0.01, F, False, False, out)   # no drift, no noise
    np.testing.assert_allclose(out[:, 0], x + 0.01 * u, rtol=0, atol=1e-15)
