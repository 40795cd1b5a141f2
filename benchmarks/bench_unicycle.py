"""Unicycle deployment of a learned navigation policy: robustness against look-ahead and turn rate.

    python benchmarks/bench_unicycle.py [--iterations 3] [--samples 30] [--seed 0]

Trains the simple navigation task briefly (the run of the deployment checks: K = 3, N = 30,
seed 0), then deploys it without ROS (``deploy.plant.lockstep_rollout``) on a noise-free
unicycle plant for look-ahead distances ``l`` and turn-rate limits ``omega_max`` (speed limit
1 m/s, the input bound), starting with heading 0 or facing the policy's first step. It prints
the robustness of the look-ahead points (what the monitor reports), the bound ``rho - l`` that
follows for the axle (a point predicate is 1-Lipschitz), the largest distance of the point from
the learned trajectory.
"""

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

from stl_pi2_ros import load_scenario
from stl_pi2_ros.deploy.controller import CommandSettings
from stl_pi2_ros.deploy.plant import PlantCore, lockstep_rollout
from stl_pi2_ros.deploy.run import load_run
from stl_pi2_ros.training.runlog import RunRecorder
from stl_pi2_ros.training.runner import Trainer, run

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--samples", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(load_scenario(ROOT / "config" / "navigation.yaml"), seed=a.seed,
                          iterations=a.iterations, samples=a.samples)
        recorder = RunRecorder(Path(tmp) / "run", trainer, record_every=-1)
        result = run(trainer, recorder.on_entry)
        recorder.close("finished")
        deployed = load_run(Path(tmp) / "run")
    s = deployed.scenario
    x_ref = result.trajectory[0]
    facing = math.atan2(x_ref[1, 1] - x_ref[0, 1], x_ref[1, 0] - x_ref[0, 0])
    print(f"navigation, K={a.iterations}, N={a.samples}, seed {a.seed}: learned (holonomic) "
          f"rho = {result.final['robustness']:.4f}, rho_min = {s.rho_min}")
    print("| l (m) | omega_max (rad/s) | initial heading | rho of the point | axle bound rho - l "
          "| max distance from the learned path (m) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for l in (0.05, 0.1, 0.2, 0.3):
        for w_max in (2.0, 4.0, 8.0):
            for name, yaw in (("0", 0.0), ("facing", facing)):
                settings = CommandSettings(cmd_mode="unicycle", look_ahead=l, max_linear=1.0,
                                           max_angular=w_max)
                plant = PlantCore(s, robot_model="unicycle", add_drift=False,
                                  initial_yaw=[yaw], look_ahead=l)
                mon = lockstep_rollout(deployed, plant, settings, add_drift=True, look_ahead=l)
                rho = mon.verdict["robustness"]
                pts = mon.trace.x
                print(f"| {l} | {w_max} | {name} | {rho:.4f} | {rho - l:.4f} | "
                      f"{np.abs(pts - x_ref).max():.3f} |")


if __name__ == "__main__":
    main()
