"""Benchmark of episode recording: write time and file size, 3-robot case.

The 3-robot case is the shape of ``config/consensus.yaml``: ``R = 3`` robots
(``n = 6``), ``M = 7`` subtasks, ``dt = 0.01`` s over 10 s (``T = 1000``
steps) and ``N = 100`` samples per iteration.  Data are random (seeded);
only shapes matter for the cost of recording.

Run::

    python benchmarks/bench_recording.py [--steps 1000] [--samples 100] [--repeat 3]

Prints, per configuration, the best-of-``repeat`` wall time of
:func:`stl_pi2_ros.recording.write_episode`, the file size, the message count
and the time of :func:`stl_pi2_ros.recording.read_episode`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from stl_pi2_ros.recording import Disc, Episode, Scene, inspect, read_episode, write_episode


def make_case(steps: int, samples: int, rng: np.random.Generator) -> tuple[Scene, Episode]:
    """Synthetic 3-robot, 7-subtask episode of ``steps`` steps and ``samples`` samples."""
    R, M = 3, 7
    scene = Scene(
        robot_names=("robot1", "robot2", "robot3"),
        discs=(
            Disc((2.0, 4.2), 0.1, "goal", "goal 1"),
            Disc((3.0, 4.2), 0.1, "goal", "goal 2"),
            Disc((2.5, 2.5), 1.2, "obstacle", "obstacle"),
        ),
        links=((0, 1), (0, 2), (1, 2)),
        subtask_labels=tuple(f"phi{i + 1}" for i in range(M)),
        task_label="phi1 & ... & phi7",
    )
    dt = 0.01
    u = rng.uniform(-1.0, 1.0, size=(steps, 2 * R))
    x0 = np.array([3.0, 0.8, 2.0, 0.8, 1.2, 0.7])
    x = np.vstack([x0, x0 + np.cumsum(u * dt, axis=0)])
    s = x[None] + 0.05 * rng.standard_normal((samples, steps + 1, 2 * R)) if samples else None
    ep = Episode(
        dt=dt, x=x, u=u,
        rho_psi=rng.standard_normal((steps + 1, M)), gamma=rng.standard_normal((steps + 1, M)),
        rho_max=np.full(M, 0.1), samples_x=s,
        metadata={"scenario": "consensus", "seed": 0, "iteration": 0},
    )
    return scene, ep


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--samples", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(12345)
    configs = [(0, 1), (args.samples, 10), (args.samples, 1)]
    print(f"3 robots, M=7, T={args.steps} steps (dt 0.01 s), best of {args.repeat}")
    print(
        f"{'samples N':>9} {'stride':>6} {'messages':>8} {'write [s]':>9} {'size [MiB]':>10} "
        f"{'read [s]':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for n_samples, stride in configs:
            scene, ep = make_case(args.steps, n_samples, rng)
            path = Path(tmp) / f"bench_{n_samples}_{stride}.mcap"
            best = np.inf
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                write_episode(path, scene, ep, sample_stride=stride)
                best = min(best, time.perf_counter() - t0)
            t0 = time.perf_counter()
            read_episode(path)
            t_read = time.perf_counter() - t0
            info = inspect(path)
            print(f"{n_samples:>9} {stride:>6} {info['message_count']:>8} {best:>9.3f} "
                  f"{path.stat().st_size / 2**20:>10.2f} {t_read:>8.3f}")


if __name__ == "__main__":
    main()
