"""The slow, obvious deployment rollout: a plain loop over steps with ``Model.commands`` and
``Model.integrate`` (what a controller and a plant do), the reference of the fused kernel's
latency, per-run starts and per-run noise.
"""

import numpy as np


def rollout(model, kff, noise, x0, delay, law, gain=1.0):
    """``x (B, T+1, n)``, ``u (B, T, n)`` with ``u_t = sat(u_hat(x_max(t-d, 0), t) + k_t)``.

    ``kff (B, T, n)``; ``noise (B, T, n)`` or None; ``x0 (B, n)``; ``delay`` in steps.
    """
    B, T, n = kff.shape
    x = np.empty((B, T + 1, n))
    u = np.empty((B, T, n))
    x[:, 0] = x0
    for t in range(T):
        seen = x[:, t - delay] if t >= delay else x[:, 0]
        u[:, t] = model.commands(seen, t, kff[:, t], law, gain)
        x[:, t + 1] = model.integrate(x[:, t], u[:, t], None if noise is None else noise[:, t])
    return x, u
