"""Figures of a sweep: curves over seeds with a spread band, trajectories, noisy runs.

The trajectory and sample-cloud figures are ``plotting.plot_trajectories`` and
``plotting.plot_samples`` (the figures of ``stl-pi2 plot``), fed with episodes built from the
run records; only the band plots and the noise ellipses are drawn here. Everything is on
Agg-backed ``Figure`` objects, as in ``plotting``: no pyplot state.

Bands: the mean over seeds ``mean_s C_s^(k)`` with the band ``mean ± std`` (population std
over seeds) at every iteration ``k``. Noise ellipses: at each time ``t`` a Gaussian fitted to
the positions of the noisy runs, ``N(mu_t, Sigma_t)``, drawn as its 2-standard-deviation
ellipse ``{p : (p - mu_t)^T Sigma_t^{-1} (p - mu_t) <= 4}`` (the paper's Fig. 4 shading).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.patches import Ellipse, Patch

from ..plotting import _new_figure, plot_samples, plot_trajectories
from ..training.runlog import episode_of, scene_of
from .tables import curves

#: Colours of the base laws, as in the convergence benchmark.
LAW_COLORS = {"ppc": "tab:red", "lin": "tab:blue", "none": "tab:gray"}
LINE_STYLES = ("-", "--", ":", "-.")


def plot_curve_panels(panels, rho_min: float, *, cost_target: float | None = None,
                      cost_label: str = "cost C", rho_ylim=None, band_alpha: float = 0.15):
    """Cost (top) and robustness (bottom) against iteration, one column per panel.

    Parameters
    ----------
    panels : list of (title, lines)
        ``lines`` is a list of ``(label, records, color, linestyle)``; each draws the mean
        over its records' seeds with a ``mean ± std`` band.
    rho_min : float
        Drawn as a dash-dotted line on the robustness axes.
    rho_ylim : (low, high), optional
        Limits of the robustness axes (a LIN curve far below rho_min would flatten the rest).
    cost_target : float, optional
        Drawn as a dotted line on the cost axes (the convergence criterion).

    Returns
    -------
    matplotlib.figure.Figure
        Axes ``2 x len(panels)``.
    """
    ncol = len(panels)
    fig = _new_figure((4.4 * ncol + 0.6, 6.4))
    axes = np.asarray(fig.subplots(2, ncol, sharex="col", squeeze=False))
    for col, (title, lines) in enumerate(panels):
        ax_c, ax_r = axes[0, col], axes[1, col]
        for label, records, color, ls in lines:
            C, rho = curves(records)
            it = np.arange(C.shape[1])
            for ax, v in ((ax_c, C), (ax_r, rho)):
                m, s = v.mean(0), v.std(0)
                ax.plot(it, m, ls, color=color, lw=1.4, label=label)
                ax.fill_between(it, m - s, m + s, color=color, alpha=band_alpha, lw=0)
        ax_c.set_title(title, fontsize=10)
        ax_r.axhline(rho_min, color="k", lw=0.8, ls="-.", label=f"rho_min = {rho_min:g}")
        if cost_target is not None:
            ax_c.axhline(cost_target, color="k", lw=0.8, ls=":", label=f"C = {cost_target:g}")
        ax_c.legend(fontsize=7, loc="best")
        ax_r.set_xlabel("iteration")
        if rho_ylim is not None:
            ax_r.set_ylim(*rho_ylim)
        for ax in (ax_c, ax_r):
            ax.grid(True, alpha=0.3)
    n = len(panels[0][1][0][1])                          # seeds of the first line
    axes[0, 0].set_ylabel(f"{cost_label} (mean ± std over {n} seeds)")
    axes[1, 0].set_ylabel("robustness rho (mean ± std)")
    return fig


def initial_and_final(scenario, record: dict, *, labels=None):
    """``plot_trajectories`` of the base law alone (theta = 0) and the record's final policy."""
    x0, u0 = scenario.rollout(base_law=record["base_law"])
    xf = np.asarray(record["x_final"], dtype=float)
    uf = np.zeros((scenario.T, scenario.m))              # not drawn
    scene = scene_of(scenario)
    rho0 = float(scenario.task.robustness(x0)[0])
    c0 = float(scenario.cost(x0, u0)[0])
    f = record["final"]
    law = record["base_law"].upper()
    labels = labels or (f"{law} theta = 0: rho = {rho0:.3f}, C = {c0:.2f}",
                        f"{law} final (seed {record['seed']}): rho = {f['robustness']:.3f}, "
                        f"C = {f['cost']:.2f}")
    return plot_trajectories(scene, episode_of(scenario, x0[0], u0[0]),
                             episode_of(scenario, xf, uf), labels=labels)


def noisy_runs(scenario, record: dict):
    """Plot the record's noisy evaluation runs (``plot_samples``) with 2-std ellipses.

    The ellipses are those of a Gaussian fitted at each time (see the module docstring).
    """
    ev = record["evaluation"]
    xs = np.asarray(ev["x"], dtype=float)                    # (runs, T+1, n)
    mean = xs.mean(axis=0)
    title = (f"{record['base_law'].upper()}, seed {record['seed']}, {xs.shape[0]} noisy runs: "
             f"C = {ev['cost_mean']:.3f} ± {ev['cost_std']:.3f}, "
             f"rho = {ev['robustness_mean']:.3f} ± {ev['robustness_std']:.3f}")
    fig = plot_samples(scene_of(scenario), episode_of(scenario, mean,
                                                      np.zeros((scenario.T, scenario.m)), xs),
                       title=title)
    ax = fig.axes[0]
    # above the sample paths (zorder 2), below the mean (4): the runs that leave it show
    ax.add_collection(PatchCollection(two_std_ellipses(xs), facecolor="0.78", edgecolor="none",
                                      zorder=2.5))
    leg = ax.get_legend()
    handles = list(getattr(leg, "legend_handles", None) or leg.legendHandles)   # mpl 3.6
    handles.append(Patch(facecolor="0.78", label="2 std of a Gaussian fit per time"))
    ax.legend(handles=handles, fontsize=8, loc="upper right")
    return fig


def two_std_ellipses(xs: np.ndarray) -> list[Ellipse]:
    """One 2-std ellipse per robot and time of the runs ``xs (runs, T+1, n)``."""
    out = []
    for i in range(xs.shape[2] // 2):
        p = xs[:, :, 2 * i:2 * i + 2]                        # (runs, T+1, 2)
        mu = p.mean(axis=0)
        d = p - mu
        cov = np.einsum("rta,rtb->tab", d, d) / p.shape[0]  # (T+1, 2, 2), population
        vals, vecs = np.linalg.eigh(cov)                     # ascending eigenvalues
        for t in range(p.shape[1]):
            major = vecs[t, :, 1]
            angle = float(np.degrees(np.arctan2(major[1], major[0])))
            w, h = 2 * 2 * np.sqrt(np.maximum(vals[t, ::-1], 0.0))   # full axes: 2 x 2 std
            out.append(Ellipse(tuple(mu[t]), float(w), float(h), angle=angle))
    return out


def save(fig, path: Path, dpi: int = 110) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
