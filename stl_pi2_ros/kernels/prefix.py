"""``base + cumsum(increments)`` in one pass: the replanner's samples from their increments.

The replanner (``deploy.replan``) samples a plan as the incumbent's rows plus the running
sum of sampled increments, ``k~_t = k_t + sum_{t' <= t} dtheta~_t'``, for 50 samples of up to
1,000 steps a PI^2 iteration. ``np.cumsum(..., out=)`` and then ``+= base`` make two passes
over the batch (1.1 ms on one core); this kernel makes one (0.2 ms), with the same operations
in the same order, so the same bits: the running sum ``acc_t = acc_{t-1} + dtheta_t`` from
``acc_0 = dtheta_0``, then ``base_t + acc_t`` (IEEE addition commutes, so the order of that
last sum's operands does not matter).
"""

from __future__ import annotations

import numpy as np

from .jit import kernel


@kernel
def base_plus_cumsum(increments, base, out):
    """``out[i, t] = base[t] + sum_{t' <= t} increments[i, t']`` for ``(N, T, d)`` arrays.

    ``base`` is ``(T, d)``; ``out`` may be a strided view (rows of a batch) of shape
    ``(N, T, d)``.
    """
    N, T, d = increments.shape
    acc = np.empty(d)               # one running sum per column, walked in memory order
    for i in range(N):
        for a in range(d):
            acc[a] = increments[i, 0, a]
            out[i, 0, a] = base[0, a] + acc[a]
        for t in range(1, T):
            for a in range(d):
                acc[a] = acc[a] + increments[i, t, a]
                out[i, t, a] = base[t, a] + acc[a]
