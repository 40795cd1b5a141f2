"""Slow, obvious reference implementations (loops and the public numpy pieces).

The compiled kernels must match these; see test_control_laws.py and test_rollout.py.
"""

import numpy as np

from stl_pi2_ros.core.dynamics import drift_matrix


def ppc_law(scenario, x, t):
    """``sum_i beta_i S_i(xi_i) grad rho_i`` at state ``x (n,)`` and step ``t``."""
    u = np.zeros(scenario.n)
    for s in scenario.subtasks:
        rho, grad = s.formula.psi.smooth(x)
        xi = s.funnel.xi(rho, t * scenario.dt)
        u += s.weight * float(s.transform(xi)) * grad
    return u


def lin_law(scenario, x, t, gain=1.0):
    return -gain * x


def saturate(u, umax):
    out = u.copy()
    for r in range(len(umax)):
        v = u[2 * r:2 * r + 2]
        nrm = np.hypot(*v)
        if nrm > umax[r]:
            out[2 * r:2 * r + 2] = v * umax[r] / nrm
    return out


def rollout(scenario, theta, law="ppc", noise=None, steps=None):
    """One rollout by plain loops; ``theta (T, m)``, ``noise (T, n)`` or None."""
    T = scenario.T if steps is None else steps
    F = drift_matrix(scenario.R, scenario.coupling, scenario.graph)
    k = np.cumsum(theta, axis=0)
    x = np.zeros((T + 1, scenario.n))
    u = np.zeros((T, scenario.m))
    x[0] = scenario.x0
    for t in range(T):
        if law == "ppc":
            uh = ppc_law(scenario, x[t], t)
        elif law == "lin":
            uh = lin_law(scenario, x[t], t, scenario.law("lin").gain)
        else:
            uh = np.zeros(scenario.n)
        u[t] = saturate(uh + k[t], scenario.input_bound)
        w = 0.0 if noise is None else noise[t]
        x[t + 1] = x[t] + scenario.dt * (F @ x[t] + u[t] + w)
    return x, u
