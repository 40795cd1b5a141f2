"""Network traffic of the node graph per step, per batch and per training, in both modes.

Computed from the protocol's own messages (``stl_pi2_ros.bandwidth``), not measured::

    python benchmarks/bench_bandwidth.py [--samples 100] [--steps 1000] [--robots 3]
                                         [--iterations 50] [--step-ms 2.0]

The defaults are the paper's sizes (B = 101 rollouts, T = 1000 steps, three robots, K = 50)
and the lockstep time per step measured on the development machine (about 2 ms).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stl_pi2_ros.bandwidth import report  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100, help="N (B = N + 1)")
    ap.add_argument("--steps", type=int, default=1000, help="T")
    ap.add_argument("--robots", type=int, default=3, help="R")
    ap.add_argument("--iterations", type=int, default=50, help="K")
    ap.add_argument("--step-ms", type=float, default=2.0, help="lockstep ms per step")
    a = ap.parse_args(argv)
    print(report(N=a.samples, T=a.steps, R=a.robots, K=a.iterations, step_ms=a.step_ms))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
