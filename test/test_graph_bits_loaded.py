"""The graph's bits under load, through a real ``ros2 launch`` (issue #18, docs/decisions.md §23).

A four-robot task the shipped files do not have (a path graph 1-2-3-4, robot 4 within a
centroid band of the three others, goals and separations) is trained through
``consensus.launch.py`` (K = 3, N = 20, seed 7) ``STL_PI2_BITS_RUNS`` times (default 6) in
each learning mode, every node its own process, with a spinning process and a BLAS-multiplying
thread beside it, the first run on a cold numba cache; every run must end with the bits of
``train`` in one process: the same ``theta`` and the same history. Needs ``ros2 launch`` and
the built, sourced package; slow: ``python -m pytest -m slow test/test_graph_bits_loaded.py``.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

import stl_pi2_ros  # noqa: E402

pytestmark = pytest.mark.slow

SCENARIO = """\
name: path4
description: four robots on a path graph; robot 4 keeps near the centroid of the others
dt: 0.01
horizon: 3.0
robots: [r1, r2, r3, r4]
initial_state: [[0.0, 0.0], [1.0, 0.2], [2.0, 0.0], [1.0, -0.8]]
dynamics: {coupling: 0.1, graph: [[1, 2], [2, 3], [3, 4]]}
input_bound: 1.0
process_noise: {std: 0.05}
rho_min: 0.01
task:
  - name: goal1
    temporal: "F[0,2.5] G[0,inf]"
    psi: [{type: point, robot: 1, op: within, center: [0.2, 1.0], radius: 0.3}]
    funnel: {rho_max: 0.3, gamma_0: -3.0, gamma_inf: 0.01, t_c: 2.5}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: goal3
    temporal: "F[0,2.5] G[0,inf]"
    psi: [{type: point, robot: 3, op: within, center: [2.0, 1.0], radius: 0.3}]
    funnel: {rho_max: 0.3, gamma_0: -3.0, gamma_inf: 0.01, t_c: 2.5}
    transform: {beta: 2.0, B: 6.0, xi_c: 0.5}
  - name: apart12
    temporal: "G[0,inf]"
    psi: [{type: pair, robots: [1, 2], op: at_least, distance: 0.5}]
    funnel: {rho_max: 1.0, gamma_0: 0.01, gamma_inf: 0.01, t_c: 3.0}
    transform: {beta: 0.2, B: 6.0, xi_c: 0.8}
  - name: centroid4
    temporal: "F[0,2] G[0,inf]"
    psi: [{type: centroid, robot: 4, others: [1, 2, 3], op: within, radius: 0.4}]
    funnel: {rho_max: 0.4, gamma_0: -2.0, gamma_inf: 0.01, t_c: 2.0}
    transform: {beta: 1.0, B: 6.0, xi_c: 0.8}
cost: {name: energy}
base_law: {type: ppc, gain: 1.0}
pi2: {iterations: 3, samples: 20, h: 10.0, cov_init: 1.0e-3, cov_min: 1.0e-6}
recording: {every: 1}
"""


def _requirements() -> str | None:
    if shutil.which("ros2") is None:
        return "needs ros2 on PATH"
    if subprocess.run(["ros2", "pkg", "prefix", "stl_pi2_ros"], capture_output=True).returncode:
        return "needs the ROS package stl_pi2_ros (build and source the workspace)"
    return None


def config_params_text() -> str:
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "config" / "consensus_params.yaml").read_text()
    assert "startup_timeout: 30.0" in text
    return text


def without(entry: dict, *keys) -> dict:
    return {k: v for k, v in entry.items() if k not in keys}


@pytest.mark.parametrize("learning", ["central", "robots"])
def test_the_launched_graph_keeps_the_bits_under_load(tmp_path, loaded_cpu, learning):
    reason = _requirements()
    if reason:
        pytest.skip(reason)
    from ros_domain import domain_id

    scenario = tmp_path / "path4.yaml"
    scenario.write_text(SCENARIO)
    K, N, seed = 3, 20, 7
    runs = int(os.environ.get("STL_PI2_BITS_RUNS", "6"))
    # the cold start compiles every kernel (one process at a time) on a loaded machine
    params = tmp_path / "params.yaml"
    params.write_text(config_params_text().replace("startup_timeout: 30.0",
                                                   "startup_timeout: 600.0"))
    over = {"cov_structure": "per_robot"} if learning == "robots" else {}
    reference = stl_pi2_ros.train(stl_pi2_ros.load_scenario(scenario), seed=seed, iterations=K,
                                  samples=N, **over)
    # the launched nodes start on a cold numba cache of their own (the first run compiles in
    # every process at once, as after an install): its races once killed a controller
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id()), PYTHONUNBUFFERED="1",
               NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    differ = []
    for i in range(runs):
        run = tmp_path / f"run{i}"
        launch = subprocess.Popen(
            ["ros2", "launch", "stl_pi2_ros", "consensus.launch.py", f"scenario:={scenario}",
             f"learning:={learning}", f"iterations:={K}", f"samples:={N}", f"seed:={seed}",
             f"out_dir:={run}", f"params_file:={params}"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        try:
            out, _ = launch.communicate(timeout=1200)
        finally:
            if launch.poll() is None:
                os.killpg(launch.pid, signal.SIGINT)
                try:
                    launch.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(launch.pid, signal.SIGKILL)
        (tmp_path / f"launch{i}.log").write_text(out)
        summary = json.loads((run / "summary.json").read_text())
        first = out.find("Traceback")                 # the first failure, not the shutdown's
        assert summary["status"] == "finished", out[max(first, 0):][:6000]
        got = np.load(run / "theta.npz")["theta_next"]
        same_history = ([without(e, "wall_s") for e in summary["history"]]
                        == [without(e, "wall_s") for e in reference.history])
        if not (np.array_equal(got, reference.theta) and same_history):
            differ.append((i, float(np.max(np.abs(got - reference.theta))), same_history))
        verdict = "same bits" if not differ or differ[-1][0] != i else differ[-1]
        print(f"{learning} run {i}: {verdict} ({time.strftime('%H:%M:%S')}, "
              f"load {os.getloadavg()[0]:.1f})")
    assert not differ, f"runs that differ (index, max |dtheta|, same history): {differ}"
