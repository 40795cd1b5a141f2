"""The compiled robustness kernels: predicates column by column, temporal folds, whole traces
and batches of traces; see ``core.stl``.
"""

from __future__ import annotations


import numpy as np
from numba import prange

from ...kernels.jit import kernel
from .predicates import LINEAR, NORM_LE
from .temporal import OP_F, OP_G


@kernel(inline="always", error_model="numpy")
def predicate_v_cols(X, j, W, C, vx, vy):
    """``v_j(x) = sum_r W[j, r] p_r - C[j]`` of ``L`` states held as columns, ``X (n, L)``,
    into ``vx, vy (L,)``: the PPC kernels' ``v``.

    Start at ``-c``, add ``w_r p_r`` robot by robot, the rollouts innermost so that the loops
    vectorise. ``predicate_column`` computes the same sums in the same order for a whole trace,
    so the law and the robustness see the same bits (test_stl checks).
    """
    L = X.shape[1]
    cx = -C[j, 0]
    cy = -C[j, 1]
    for b in range(L):
        vx[b] = cx
        vy[b] = cy
    for r in range(W.shape[1]):
        w = W[j, r]
        if w != 0.0:
            for b in range(L):
                vx[b] += w * X[2 * r, b]
                vy[b] += w * X[2 * r + 1, b]


@kernel
def predicate_column(xT, j, kind, W, C, Rr, A, t0, t1, vx, vy, out):
    """``out[t] = h_j(x_t)`` for ``t = t0..t1`` of one trace ``xT (n, T+1)`` (time last).

    ``predicate_v_cols`` term by term, over the whole column, which the compiler vectorises
    over time. ``vx``, ``vy`` (T+1,) are scratch.
    """
    # the loops index slices from 0: a start the compiler cannot prove non-negative costs a
    # wraparound check per element and the vector loop
    L = t1 + 1 - t0
    ax = vx[t0:t1 + 1]
    ay = vy[t0:t1 + 1]
    o = out[t0:t1 + 1]
    c0 = C[j, 0]
    c1 = C[j, 1]
    R = W.shape[1]
    r0 = 0
    while r0 < R and W[j, r0] == 0.0:
        r0 += 1
    if r0 == R:
        for t in range(L):
            ax[t] = -c0
            ay[t] = -c1
    else:
        w = W[j, r0]
        px = xT[2 * r0][t0:t1 + 1]
        py = xT[2 * r0 + 1][t0:t1 + 1]
        for t in range(L):
            ax[t] = -c0 + w * px[t]
            ay[t] = -c1 + w * py[t]
        for r in range(r0 + 1, R):
            w = W[j, r]
            if w != 0.0:
                px = xT[2 * r][t0:t1 + 1]
                py = xT[2 * r + 1][t0:t1 + 1]
                for t in range(L):
                    ax[t] += w * px[t]
                    ay[t] += w * py[t]
    k = kind[j]
    rr = Rr[j]
    if k == LINEAR:
        a0 = A[j, 0]
        a1 = A[j, 1]
        for t in range(L):
            o[t] = a0 * ax[t] + a1 * ay[t] - rr
    elif k == NORM_LE:
        for t in range(L):
            o[t] = rr - np.sqrt(ax[t] * ax[t] + ay[t] * ay[t])
    else:
        for t in range(L):
            o[t] = np.sqrt(ax[t] * ax[t] + ay[t] * ay[t]) - rr


@kernel
def psi_column(xT, i, kind, W, C, Rr, A, sub_start, t0, t1, vx, vy, h, out):
    """``out[t] = rho^psi_i(x_t) = min_j h_j(x_t)`` for ``t = t0..t1``; ``h`` (T+1,) is scratch."""
    j0 = sub_start[i]
    predicate_column(xT, j0, kind, W, C, Rr, A, t0, t1, vx, vy, out)
    o = out[t0:t1 + 1]
    hh = h[t0:t1 + 1]
    for j in range(j0 + 1, sub_start[i + 1]):
        predicate_column(xT, j, kind, W, C, Rr, A, t0, t1, vx, vy, h)
        for t in range(t1 + 1 - t0):
            a = o[t]
            b = hh[t]
            # a NaN predicate makes the conjunction NaN wherever it stands: take b when it is
            # smaller or NaN, and never replace a NaN already taken
            o[t] = b if (a == a and not b >= a) else a


@kernel
def _window_min(r):
    # four running minima: the comparisons of one do not wait for the others'
    m0 = np.inf
    m1 = np.inf
    m2 = np.inf
    m3 = np.inf
    n = r.shape[0]
    t = 0
    while t + 4 <= n:
        a = r[t]
        b = r[t + 1]
        c = r[t + 2]
        d = r[t + 3]
        m0 = a if a < m0 else m0
        m1 = b if b < m1 else m1
        m2 = c if c < m2 else m2
        m3 = d if d < m3 else m3
        t += 4
    while t < n:
        a = r[t]
        m0 = a if a < m0 else m0
        t += 1
    m0 = m1 if m1 < m0 else m0
    m2 = m3 if m3 < m2 else m2
    return m2 if m2 < m0 else m0


@kernel
def _window_max(r):
    m0 = -np.inf
    m1 = -np.inf
    m2 = -np.inf
    m3 = -np.inf
    n = r.shape[0]
    t = 0
    while t + 4 <= n:
        a = r[t]
        b = r[t + 1]
        c = r[t + 2]
        d = r[t + 3]
        m0 = a if a > m0 else m0
        m1 = b if b > m1 else m1
        m2 = c if c > m2 else m2
        m3 = d if d > m3 else m3
        t += 4
    while t < n:
        a = r[t]
        m0 = a if a > m0 else m0
        t += 1
    m0 = m1 if m1 > m0 else m0
    m2 = m3 if m3 > m2 else m2
    return m2 if m2 > m0 else m0


@kernel
def temporal_fold(r, windows, i, q):
    """``rho^{phi_i}`` at time 0 from the per-time robustness ``r (T+1,)`` of its ``psi``.

    ``windows`` is ``Task.windows``; only ``r[first..last]`` is read. ``q`` (T+1,) int64 is
    scratch for the sliding minimum (a monotone queue of sample indices).
    """
    T = r.shape[0] - 1
    op = windows[i, 0]
    lo = windows[i, 1]
    hi = windows[i, 2]
    clo = windows[i, 3]
    chi = windows[i, 4]
    first = windows[i, 5]
    u = r[first:windows[i, 6] + 1]       # the samples read, indexed from 0 (t = first + k)
    nan = False
    for k in range(u.shape[0]):
        nan |= u[k] != u[k]
    if nan:
        return np.nan
    if op == OP_G:
        return _window_min(u)
    if op == OP_F:
        return _window_max(u)
    # F[lo,hi] G[clo,chi]: the max over t1 = lo..last1 of the min over the inner window
    # [t1 + clo, min(t1 + chi, T)]; instants t1 whose inner window starts after T are dropped.
    # Here first = lo + clo, so t1 = lo + k has its window from u[k].
    n1 = min(hi, T - clo) - lo + 1
    best = -np.inf
    if chi < 0:
        # suffix minimum, from the end
        m = np.inf
        for k in range(u.shape[0] - 1, -1, -1):
            v = u[k]
            m = v if v < m else m
            if k < n1 and m > best:
                best = m
        return best
    w = chi - clo + 1                    # inner window width
    L = u.shape[0]
    head = 0
    tail = 0
    nxt = 0                              # the next sample to enter the queue
    for k in range(n1):
        end = min(k + w, L)
        while nxt < end:
            v = u[nxt]
            while tail > head and u[q[tail - 1]] >= v:
                tail -= 1
            q[tail] = nxt
            tail += 1
            nxt += 1
        while q[head] < k:
            head += 1
        m = u[q[head]]
        if m > best:
            best = m
    return best


@kernel
def trace_robustness(x, kind, W, C, Rr, A, sub_start, windows, rho_psi, sub):
    """One trace ``x (T+1, n)``: ``sub[i] = rho^{phi_i}``; returns ``min_i sub[i]``.

    With ``rho_psi`` of shape ``(T+1, M)`` it also gets every sample's ``rho^psi``; with
    ``rho_psi`` of shape ``(0, M)`` the predicates are evaluated only at the samples each
    operator reads.
    """
    S, n = x.shape
    M = windows.shape[0]
    full = rho_psi.shape[0] == S
    t_lo = 0
    t_hi = S - 1
    if not full:
        t_lo = S
        t_hi = 0
        for i in range(M):
            t_lo = min(t_lo, windows[i, 5])
            t_hi = max(t_hi, windows[i, 6])
    buf = np.empty((n + 3 + M, S))
    xT = buf[:n]
    xs = x[t_lo:t_hi + 1]
    for r in range(n // 2):              # transposed, one robot's (p_x, p_y) at a time
        px = xT[2 * r][t_lo:t_hi + 1]
        py = xT[2 * r + 1][t_lo:t_hi + 1]
        for t in range(xs.shape[0]):
            px[t] = xs[t, 2 * r]
            py[t] = xs[t, 2 * r + 1]
    vx = buf[n]
    vy = buf[n + 1]
    h = buf[n + 2]
    cols = buf[n + 3:]                   # rho^psi, (M, T+1)
    q = np.empty(S, dtype=np.int64)
    rho = np.inf
    for i in range(M):
        t0 = 0 if full else windows[i, 5]
        t1 = S - 1 if full else windows[i, 6]
        psi_column(xT, i, kind, W, C, Rr, A, sub_start, t0, t1, vx, vy, h, cols[i])
        v = temporal_fold(cols[i], windows, i, q)
        sub[i] = v
        if rho == rho and not v >= rho:          # NaN-propagating min, as np.min
            rho = v
    if full:
        for t in range(S):
            for i in range(M):
                rho_psi[t, i] = cols[i, t]
    return rho


@kernel
def temporal_robustness(rho_psi, windows, sub):
    """One trace's ``rho_psi (T+1, M)``: ``sub[i] = rho^{phi_i}``; returns ``min_i sub[i]``."""
    S, M = rho_psi.shape
    col = np.empty(S)
    q = np.empty(S, dtype=np.int64)
    rho = np.inf
    for i in range(M):
        # a contiguous copy: the fold reads it faster, and it is compiled for one layout only
        for t in range(S):
            col[t] = rho_psi[t, i]
        v = temporal_fold(col, windows, i, q)
        sub[i] = v
        if rho == rho and not v >= rho:
            rho = v
    return rho


@kernel(parallel=True)
def _trace_batch(x, kind, W, C, Rr, A, sub_start, windows, rho_psi, sub, rho):
    """``trace_robustness`` of every trace of ``x (B, T+1, n)``, in parallel."""
    for b in prange(x.shape[0]):
        rho[b] = trace_robustness(x[b], kind, W, C, Rr, A, sub_start, windows, rho_psi[b],
                                  sub[b])


@kernel(parallel=True)
def _temporal_batch(rho_psi, windows, sub, rho):
    """``temporal_robustness`` of every trace of ``rho_psi (B, T+1, M)``, in parallel."""
    for b in prange(rho_psi.shape[0]):
        rho[b] = temporal_robustness(rho_psi[b], windows, sub[b])
