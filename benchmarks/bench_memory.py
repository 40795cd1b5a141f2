"""The memory estimate of a run (``stl_pi2_ros.training.memory``) beside the measured peak.

    python benchmarks/bench_memory.py [--iterations 3]

The peak is what ``tracemalloc`` sees numpy allocate during a training that records every
iteration as ``stl-pi2 train`` does (``runlog.RunRecorder``, episodes written in the
background; numpy reports its array buffers to it); the estimate must not be below it.
"""

import argparse
import tempfile
import tracemalloc
from pathlib import Path

from stl_pi2_ros import Trainer, load_scenario, train
from stl_pi2_ros.training.memory import estimate, gib
from stl_pi2_ros.training.runlog import RunRecorder
from stl_pi2_ros.training.runner import run


def recorded_training(s, iterations: int, N: int) -> None:
    """A training that records every iteration, into a directory removed afterwards."""
    with tempfile.TemporaryDirectory() as out:
        tr = Trainer(s, iterations=iterations, samples=N)
        recorder = RunRecorder(out, tr, record_every=1)
        run(tr, recorder.on_entry)
        recorder.close()


CONFIG = Path(__file__).resolve().parents[1] / "config"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=3)
    args = ap.parse_args()
    print(f"{'scenario':18} {'N':>4} {'T':>5}  {'estimate':>10} {'measured peak':>14}  ratio")
    for name, N in (("consensus", 100), ("consensus", 400), ("navigation", 100),
                    ("navigation_noisy", 100)):
        s = load_scenario(CONFIG / f"{name}.yaml")
        train(s, iterations=1, samples=N)                  # compile outside the measurement
        est = estimate(s.T, s.n, len(s.subtasks), N, noise=s.has_noise).total
        tracemalloc.start()
        recorded_training(s, args.iterations, N)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        print(f"{name:18} {N:4d} {s.T:5d}  {gib(est):>10} {gib(peak):>14}  {est / peak:5.2f}")


if __name__ == "__main__":
    main()
