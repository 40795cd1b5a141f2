"""Tests of stl_pi2_ros.plotting on a short synthetic run directory."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from stl_pi2_ros.plotting import (
    PLOT_FILES,
    load_run,
    plot_convergence,
    plot_funnels,
    plot_run,
    plot_samples,
    plot_trajectories,
)
from stl_pi2_ros.recording import Disc, Episode, Scene, episode_path, write_episode

REPO = Path(__file__).resolve().parents[1]
R, T, M, N = 3, 40, 3, 6
DT = 0.05
LABELS = ("F[0,7] G[0,inf] (|p1 - (2.0, 4.2)| <= 0.1)", "G[0,inf] (|p1 - p2| <= 1.1)",
          "F[0,3] G[0,inf] (|p3 - (p1 + p2)/2| <= 0.1)")


def make_scene() -> Scene:
    return Scene(("robot1", "robot2", "robot3"),
                 (Disc((2.0, 4.2), 0.1, "goal", "goal 1"),
                  Disc((2.5, 2.5), 1.2, "obstacle", "obstacle"),
                  Disc((1.0, 1.0), 0.4, "region", "")),
                 ((0, 1), (0, 2)), LABELS, " & ".join(LABELS))


def make_episode(rng: np.random.Generator, iteration: int, samples: bool) -> Episode:
    u = rng.uniform(-1, 1, size=(T, 2 * R))
    x0 = np.array([3.0, 0.8, 2.0, 0.8, 1.2, 0.7])
    x = np.vstack([x0, x0 + np.cumsum(u * DT, axis=0)])
    t = np.arange(T + 1) * DT
    gamma = np.tile(-1.0 + 0.9 * (1 - np.exp(-t))[:, None], (1, M))
    return Episode(
        dt=DT, x=x, u=u, rho_psi=gamma + rng.uniform(0, 0.1, size=(T + 1, M)), gamma=gamma,
        rho_max=np.full(M, 0.2),
        samples_x=x[None] + 0.05 * rng.standard_normal((N, T + 1, 2 * R)) if samples else None,
        metadata={"iteration": iteration, "scenario": "synthetic"},
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    rng = np.random.default_rng(99)
    d = tmp_path_factory.mktemp("run")
    scene = make_scene()
    write_episode(episode_path(d, 0), scene, make_episode(rng, 0, True))
    write_episode(episode_path(d, 5), scene, make_episode(rng, 5, False))
    history = [{"iteration": k, "cost": 10.0 / (k + 1), "robustness": -0.5 + 0.1 * k,
                "lam": 2.0 * k, "wall_s": 0.1 * k} for k in range(6)]
    summary = {"scenario": "synthetic", "stl": scene.task_label, "base_law": "ppc", "seed": 3,
               "rho_min": 0.02, "final": {"cost": history[-1]["cost"],
                                          "robustness": history[-1]["robustness"],
                                          "subtask_robustness": [0.0] * M}, "history": history}
    (d / "summary.json").write_text(json.dumps(summary))
    return d


def test_plot_run_writes_four_pngs(run_dir, tmp_path):
    paths = plot_run(run_dir, tmp_path / "plots")
    assert [p.name for p in paths] == list(PLOT_FILES)
    for p in paths:
        assert p.is_file() and p.stat().st_size > 5_000, p
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    default = plot_run(run_dir)
    assert all(p.parent == run_dir / "plots" for p in default)


def test_trajectories_figure(run_dir):
    _, eps = load_run(run_dir)
    assert [it for it, _, _ in eps] == [0, 5]
    (_, scene, first), (_, _, last) = eps
    fig = plot_trajectories(scene, first, last)
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    lines = ax.get_lines()
    assert len(lines) == 2 * R                      # initial + final per robot
    np.testing.assert_array_equal(lines[R].get_xydata(), last.x[:, 0:2])
    np.testing.assert_array_equal(lines[0].get_xydata(), first.x[:, 0:2])
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    assert len(circles) == len(scene.discs)
    assert circles[1].radius == 1.2
    scatters = [c for c in ax.collections if not isinstance(c, LineCollection)]
    assert len(scatters) == 2 * 4                   # 4 marked times, both trajectories
    np.testing.assert_allclose(scatters[-1].get_offsets(), last.x[T].reshape(R, 2))
    assert ax.get_aspect() == 1.0
    assert len(plot_trajectories(scene, first).axes[0].get_lines()) == R


def test_samples_figure(run_dir):
    _, eps = load_run(run_dir)
    _, scene, ep = eps[0]
    fig = plot_samples(scene, ep)
    (ax,) = fig.axes
    assert ax.get_xlabel() == "x [m]" and ax.get_ylabel() == "y [m]"
    assert len(ax.get_lines()) == R                 # mean per robot
    clouds = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(clouds) == R and all(len(c.get_segments()) == N for c in clouds)
    np.testing.assert_allclose(clouds[2].get_segments()[4], ep.samples_x[4, :, 4:6])
    assert "6 samples" in ax.get_title()


def test_convergence_figure(run_dir):
    summary = json.loads((run_dir / "summary.json").read_text())
    fig = plot_convergence(summary)
    ax_c, ax_r = fig.axes
    assert ax_c.get_ylabel() == "cost C"
    assert ax_r.get_ylabel() == "robustness rho" and ax_r.get_xlabel() == "iteration"
    (cost,) = ax_c.get_lines()
    np.testing.assert_allclose(cost.get_ydata(), [h["cost"] for h in summary["history"]])
    rho, rho_min = ax_r.get_lines()
    np.testing.assert_allclose(rho.get_xdata(), range(6))
    assert set(rho_min.get_ydata()) == {0.02}
    del summary["rho_min"]
    assert len(plot_convergence(summary).axes[1].get_lines()) == 1
    with pytest.raises(ValueError):
        plot_convergence({"history": []})


def test_funnels_figure(run_dir):
    _, eps = load_run(run_dir)
    _, scene, ep = eps[-1]
    fig = plot_funnels(scene, ep)
    assert len(fig.axes) == M
    for i, ax in enumerate(fig.axes):
        assert ax.get_xlabel() == "time [s]"
        assert ax.get_title().replace("\n", " ") == LABELS[i]
        rho, gamma, top = ax.get_lines()
        np.testing.assert_allclose(rho.get_ydata(), ep.rho_psi[:, i])
        np.testing.assert_allclose(gamma.get_ydata(), ep.gamma[:, i])
        assert set(top.get_ydata()) == {0.2}
        np.testing.assert_allclose(rho.get_xdata()[-1], T * DT)
        assert len(ax.collections) == 1            # shaded funnel


def test_no_pyplot_global_state(run_dir, tmp_path):
    code = ("import sys; from stl_pi2_ros.plotting import plot_run; "
            f"plot_run({str(run_dir)!r}, {str(tmp_path)!r}); "
            "sys.exit(int('matplotlib.pyplot' in sys.modules))")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env).returncode == 0


def test_plot_run_errors(tmp_path):
    with pytest.raises(ValueError, match="summary.json"):
        plot_run(tmp_path)


def test_plot_run_skips_damaged_episode_and_needs_no_episodes(run_dir, tmp_path):
    import shutil

    d = tmp_path / "run"
    shutil.copytree(run_dir, d, ignore=shutil.ignore_patterns("plots"))
    (d / "episodes" / "iter_009.mcap").write_bytes(b"\x89MCAP0\r\nnot really")
    with pytest.warns(RuntimeWarning, match="iter_009"):
        paths = plot_run(d)
    assert [p.name for p in paths] == list(PLOT_FILES)
    for p in (d / "episodes").glob("*.mcap"):
        p.unlink()
    assert [p.name for p in plot_run(d, tmp_path / "only")] == ["convergence.png"]
