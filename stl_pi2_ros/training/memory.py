"""How much memory a training run needs, estimated before anything is allocated.

A run holds a few arrays of ``B = N + 1`` rollouts of ``T`` steps at once (float64, 8 bytes):

============================================  ===========================  =======================
what                                          shape                        why at the same time
============================================  ===========================  =======================
parameters ``theta`` and feedforward ``k_t``  2 x 2 x (B, T, m)            this batch's and the
                                                                           previous one's
states and inputs ``x``, ``u``                3 x (B, T+1, n) + (B, T, m)  a ring of three pairs
                                                                           (``RolloutBuffers``)
PI^2 sampling (the standard normals)          (N, T, m)                    ``PI2.ask`` (the samples
                                                                           go into ``theta``)
episodes waiting to be written                2 x ((N, T+1, n)             ``runlog.RunRecorder``:
                                              + (T+1, n + 2M) + (T, m))    at most two wait
the episode writer: its chunk (1 MiB, grown   4 MiB + 128 bytes per pose   the one being written
by doubling) and compressed copy; the sample  of the sample cloud
cloud's Paths and line strips                 (N R (T // stride + 1))
process noise (only with noise)               2 x (B, T, n)                drawn, then stacked
robustness ``rho_psi`` and window minima      (B, T+1, M) + 4 x (B, T+1)   inside ``Trainer.tell``
covariances ``C_t`` (old and new)             2 x (T, m, m)
funnel edges ``gamma``                        (T+1, M)
============================================  ===========================  =======================

Not all of these are alive at the same instant, so the sum is an upper bound;
``benchmarks/bench_memory.py`` prints it beside the measured peak (docs/performance.md, "Memory").
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from ..errors import ConfigError

#: Bytes of one float64.
F64 = 8
#: Refuse a run whose estimate exceeds this fraction of the available memory.
HEADROOM = 0.9


@dataclass(frozen=True)
class MemoryEstimate:
    """Bytes a run needs, by term (see the module table)."""

    samples: int
    steps: int
    inputs: int
    subtasks: int
    terms: dict

    @property
    def total(self) -> int:
        return int(sum(self.terms.values()))

    def describe(self) -> str:
        parts = ", ".join(f"{k} {gib(v)}" for k, v in
                          sorted(self.terms.items(), key=lambda kv: -kv[1]) if v)
        return (f"N = {self.samples} samples x T = {self.steps} steps x m = {self.inputs} "
                f"inputs need about {gib(self.total)} ({parts})")


def episode_sample_stride(T: int) -> int:
    """The time stride of a recorded episode's sample cloud: about 100 time samples per sample
    path keeps an episode near 1 MiB (5 MiB at stride 1). ``runlog`` records with it.
    """
    return max(1, T // 100)


def gib(n_bytes: float) -> str:
    """``n_bytes`` in GiB (or MiB below one GiB), for messages."""
    if n_bytes >= 2 ** 30:
        return f"{n_bytes / 2 ** 30:.1f} GiB"
    return f"{n_bytes / 2 ** 20:.1f} MiB"


def estimate(T: int, n: int, M: int, N: int, *, noise: bool) -> MemoryEstimate:
    """Upper bound of the memory of a run with ``N`` samples of ``T`` steps.

    Parameters
    ----------
    T : int
        Steps per rollout (``T + 1`` samples).
    n : int
        State (and input) dimension, ``n = m = 2 R``.
    M : int
        Number of subtasks.
    N : int
        Samples per iteration; ``B = N + 1`` rollouts per batch.
    noise : bool
        Whether the scenario has process noise.
    """
    B = N + 1
    m = n
    terms = {
        "theta and k_t": 4 * B * T * m,
        "x and u": 3 * (B * (T + 1) * n + B * T * m),
        "sampling": N * T * m,
        "episodes": 2 * (N * (T + 1) * n + (T + 1) * (n + 2 * M) + T * m),
        # in float64 units: 4 MiB, and 128 bytes per pose of the sample cloud at the
        # recorder's stride
        "episode writer": (4 << 20) // F64
        + 16 * N * (n // 2) * (T // episode_sample_stride(T) + 1),
        "noise": 2 * B * T * n if noise else 0,
        "robustness": B * (T + 1) * (M + 4),
        "covariances": 2 * T * m * m,
        "funnels": (T + 1) * M,
    }
    return MemoryEstimate(N, T, m, M, {k: F64 * v for k, v in terms.items()})


def available_bytes() -> int | None:
    """Memory available to a new allocation: ``MemAvailable`` of ``/proc/meminfo`` (Linux),
    else the free physical pages; None if the system does not tell.
    """
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check(est: MemoryEstimate, available: int | None = None) -> None:
    """Refuse a run that does not fit: ``ConfigError`` with the estimate, the sizes that cause
    it and the memory available. ``available`` defaults to ``available_bytes()``.
    """
    if available is None:
        available = available_bytes()
    if available is None or est.total <= HEADROOM * available:
        return
    raise ConfigError(f"a run of {est.describe()}, but {gib(available)} are available; "
                      f"lower pi2.samples (--samples) or the horizon, or raise dt")
