"""Figures of a training run from its ``summary.json`` and recorded episodes.

Everything is drawn on :class:`matplotlib.figure.Figure` objects with the Agg
canvas; ``matplotlib.pyplot`` is never imported, so no global figure state
leaks.  Each ``plot_*`` function returns its Figure (tests inspect axes,
labels and artists); :func:`plot_run` saves them as PNGs.

Symbols
-------
=============  ===========================  ===================================
symbol         code                         meaning
=============  ===========================  ===================================
``R``          ``scene.n_robots``           number of robots; robot ``i`` is ``x[:, 2i:2i+2]``
``T``          ``episode.n_steps``          number of steps (``T + 1`` samples)
``M``          ``scene.n_subtasks``         number of subtasks
``N``          ``samples_x.shape[0]``       sampled rollouts of an iteration
``C``          ``history[k]['cost']``       cost of iteration ``k``'s mean policy
``rho``        ``history[k]['robustness']`` robustness of iteration ``k``'s mean policy
=============  ===========================  ===================================

Files written by :func:`plot_run` (default ``run_dir/plots``):

* ``trajectories.png`` -- first and last recorded iteration in the plane
  (Fig. 1a / Fig. 6 style);
* ``samples.png`` -- the sample cloud of the last iteration that recorded
  samples, with its mean trajectory (Fig. 1b);
* ``convergence.png`` -- cost and robustness vs iteration;
* ``funnels.png`` -- ``rho_psi_i(t)`` inside ``[gamma_i(t), rho_max_i]`` for
  the last recorded iteration.
"""

from __future__ import annotations

import json
import os
import re
import textwrap
import warnings
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from .errors import RecordingError
from .recording import Episode, Scene, inspect, read_episode

__all__ = [
    "plot_trajectories",
    "plot_samples",
    "plot_convergence",
    "plot_funnels",
    "plot_run",
    "load_run",
    "PLOT_FILES",
]

#: File names written by :func:`plot_run`, in order.
PLOT_FILES = ("trajectories.png", "samples.png", "convergence.png", "funnels.png")

_DISC_STYLE = {
    "goal": dict(facecolor=(0.10, 0.70, 0.20, 0.25), edgecolor=(0.05, 0.45, 0.10), linewidth=1.2),
    "obstacle": dict(facecolor=(0.85, 0.10, 0.10, 0.25), edgecolor=(0.60, 0.05, 0.05),
                     linewidth=1.2, hatch="//"),
    "region": dict(facecolor=(0.20, 0.40, 0.90, 0.15), edgecolor=(0.15, 0.30, 0.70), linewidth=1.0,
                   linestyle="--"),
}
_TIME_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def _new_figure(figsize: tuple[float, float]) -> Figure:
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _robot_colors(n: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def _xy(x: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
    return x[:, 2 * i], x[:, 2 * i + 1]


def _check_episode(scene: Scene, ep: Episode, name: str) -> np.ndarray:
    x = np.asarray(ep.x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2 * scene.n_robots:
        raise ValueError(f"{name}.x must have shape (T+1, {2 * scene.n_robots}), got {x.shape}")
    return x


def _draw_discs(ax, scene: Scene) -> None:
    for d in scene.discs:
        ax.add_patch(Circle(d.center, d.radius, **_DISC_STYLE[d.kind], zorder=1))
        if d.label:
            ax.annotate(d.label, (d.center[0], d.center[1] + d.radius), textcoords="offset points",
                        xytext=(0, 3), ha="center", va="bottom", fontsize=8, zorder=5)


def _marker_indices(n_samples: int, n_markers: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_samples - 1, n_markers).round().astype(int))


def _fit_limits(ax, scene: Scene, arrays: Sequence[np.ndarray]) -> None:
    pts = [a.reshape(-1, 2) for a in arrays if a.size]
    for d in scene.discs:
        c = np.asarray(d.center)
        pts.append(np.array([c - d.radius, c + d.radius]))
    if not pts:
        return
    allp = np.concatenate(pts)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not len(allp):
        return
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.05 * max(float(np.max(hi - lo)), 1e-3)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)


def _positions(x: np.ndarray) -> np.ndarray:
    """(T+1, n) -> (T+1, R, 2)."""
    return x.reshape(x.shape[0], -1, 2)


def plot_trajectories(
    scene: Scene,
    initial: Episode,
    final: Episode | None = None,
    *,
    n_markers: int = 4,
    labels: tuple[str, str] = ("initial", "final"),
) -> Figure:
    """Initial and final trajectories of every robot in the plane.

    Draws the scene's discs, one dashed line per robot for ``initial`` and one
    solid line per robot for ``final`` (so ``2 R`` lines, or ``R`` without
    ``final``), the robots' positions at ``n_markers`` evenly spaced times as
    markers (hollow for ``initial``) and the formation links at those times
    for the final trajectory.

    Parameters
    ----------
    scene : Scene
    initial : Episode
        E.g. iteration 0 (base law alone).
    final : Episode, optional
    n_markers : int, optional
        Number of marked times (default 4).
    labels : tuple of str, optional
        Legend names of the two episodes.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if int(n_markers) < 1:
        raise ValueError(f"n_markers must be >= 1, got {n_markers}")
    xi = _check_episode(scene, initial, "initial")
    xf = _check_episode(scene, final, "final") if final is not None else None
    fig = _new_figure((6.4, 6.0))
    ax = fig.add_subplot()
    _draw_discs(ax, scene)
    colors = _robot_colors(scene.n_robots)
    for i, name in enumerate(scene.robot_names):
        ax.plot(*_xy(xi, i), ls="--", lw=1.2, color=colors[i],
                alpha=0.7 if xf is not None else 1.0, label=f"{name} {labels[0]}", zorder=3)
    if xf is not None:
        for i, name in enumerate(scene.robot_names):
            ax.plot(*_xy(xf, i), ls="-", lw=1.8,
                    color=colors[i], label=f"{name} {labels[1]}", zorder=4)
    handles = [Line2D([], [], color=colors[i], lw=2.0, label=name)
               for i, name in enumerate(scene.robot_names)]
    handles.append(Line2D([], [], color="0.3", ls="--", lw=1.2, label=labels[0]))
    if xf is not None:
        handles.append(Line2D([], [], color="0.3", ls="-", lw=1.8, label=labels[1]))
    time_handles = []
    for which, x, ep in (("initial", xi, initial), ("final", xf, final)):
        if x is None:
            continue
        idx = _marker_indices(x.shape[0], int(n_markers))
        pos = _positions(x)
        for j, k in enumerate(idx):
            mk = _TIME_MARKERS[j % len(_TIME_MARKERS)]
            filled = which == "final" or xf is None
            ax.scatter(pos[k, :, 0], pos[k, :, 1], marker=mk, s=40, zorder=6,
                       c=colors if filled else "none", edgecolors=colors, linewidths=1.2)
            if filled:
                time_handles.append(Line2D([], [], ls="", marker=mk, color="0.3",
                                           label=f"t = {k * float(ep.dt):.2f} s"))
            if scene.links and filled:
                segs = [[pos[k, a], pos[k, b]] for a, b in scene.links]
                ax.add_collection(LineCollection(segs, colors="0.5", linewidths=0.8, zorder=2))
    _fit_limits(ax, scene, [xi] + ([xf] if xf is not None else []))
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.set_title(_wrap(scene.task_label or "trajectories", 70), fontsize=9)
    ax.legend(handles=handles + time_handles, fontsize=7, loc="best", ncols=2)
    return fig


def plot_samples(scene: Scene, episode: Episode, *, title: str | None = None) -> Figure:
    """An iteration's sample cloud with its mean trajectory highlighted.

    Each robot's ``N`` sampled paths are one thin grey
    :class:`~matplotlib.collections.LineCollection` (``N`` segments); the
    recorded mean rollout is one coloured line per robot (``R`` lines).

    Parameters
    ----------
    scene : Scene
    episode : Episode
        Its ``samples_x`` ``(N, T_s, n)`` may be None (only the mean is drawn).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    x = _check_episode(scene, episode, "episode")
    fig = _new_figure((6.4, 6.0))
    ax = fig.add_subplot()
    _draw_discs(ax, scene)
    colors = _robot_colors(scene.n_robots)
    s = None if episode.samples_x is None else np.asarray(episode.samples_x, dtype=float)
    if s is not None and (s.ndim != 3 or s.shape[2] != 2 * scene.n_robots):
        raise ValueError(
            f"episode.samples_x must have shape (N, T_s, {2 * scene.n_robots}), got {s.shape}")
    if s is not None:
        for i in range(scene.n_robots):
            segs = s[:, :, 2 * i:2 * i + 2]
            ax.add_collection(LineCollection(list(segs), colors="0.55",
                              linewidths=0.5, alpha=0.6, zorder=2))
    for i, name in enumerate(scene.robot_names):
        ax.plot(*_xy(x, i), color=colors[i], lw=2.0, label=f"{name} mean", zorder=4)
    _fit_limits(ax, scene, [x] + ([s] if s is not None else []))
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    n = 0 if s is None else s.shape[0]
    it = episode.metadata.get("iteration") if isinstance(episode.metadata, Mapping) else None
    default = f"iteration {it}: {n} samples" if it is not None else f"{n} samples"
    if s is None:
        default += " (none recorded)"
    ax.set_title(title if title is not None else default)
    handles = [Line2D([], [], color="0.55", lw=0.8, label="samples")] if s is not None else []
    handles += [Line2D([], [], color=colors[i], lw=2.0, label=f"{name} mean")
                for i, name in enumerate(scene.robot_names)]
    ax.legend(handles=handles, fontsize=8, loc="best")
    return fig


def plot_convergence(summary: Mapping[str, Any]) -> Figure:
    """Cost and robustness of the mean policy vs iteration (two stacked axes).

    Parameters
    ----------
    summary : dict
        ``summary.json`` content: ``history`` entries with ``iteration``,
        ``cost`` and ``robustness``; ``rho_min`` (optional) is drawn as a
        dashed horizontal line on the robustness axes.

    Returns
    -------
    matplotlib.figure.Figure
        Axes ``[cost, robustness]``.
    """
    hist = summary.get("history") if isinstance(summary, Mapping) else None
    if not isinstance(hist, Sequence) or not hist:
        raise ValueError("summary must contain a non-empty 'history' list")
    try:
        it = np.array([float(h["iteration"]) for h in hist])
        cost = np.array([float(h["cost"]) for h in hist])
        rho = np.array([float(h["robustness"]) for h in hist])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(
            f"summary history entries need 'iteration', 'cost', 'robustness': {exc}") from None
    fig = _new_figure((6.4, 5.2))
    ax_c, ax_r = fig.subplots(2, 1, sharex=True)
    ax_c.plot(it, cost, "-o", ms=3, color="C0", label="cost C")
    ax_c.set_ylabel("cost C")
    ax_c.grid(True, alpha=0.3)
    ax_r.plot(it, rho, "-o", ms=3, color="C1", label="robustness rho")
    rho_min = summary.get("rho_min")
    if rho_min is not None:
        ax_r.axhline(float(rho_min), ls="--", color="k", lw=1.0,
                     label=f"rho_min = {float(rho_min):g}")
    ax_r.set_ylabel("robustness rho")
    ax_r.set_xlabel("iteration")
    ax_r.grid(True, alpha=0.3)
    ax_r.legend(fontsize=8, loc="best")
    parts = [str(summary[k]) for k in ("scenario", "base_law") if summary.get(k) is not None]
    if summary.get("seed") is not None:
        parts.append(f"seed {summary['seed']}")
    if parts:
        ax_c.set_title(" / ".join(parts))
    return fig


def plot_funnels(scene: Scene, episode: Episode) -> Figure:
    """One subplot per subtask: ``rho_psi_i(t)`` inside the funnel.

    Each axes holds three lines -- ``rho_psi_i`` (solid), ``gamma_i`` (lower
    edge) and ``rho_max_i`` (upper edge) -- the shaded funnel between the
    edges, the subtask's STL string as title and ``'time [s]'`` as x label.

    Parameters
    ----------
    scene : Scene
    episode : Episode

    Returns
    -------
    matplotlib.figure.Figure
        One axes per subtask (unused grid cells removed).
    """
    mm = scene.n_subtasks
    rho = np.asarray(episode.rho_psi, dtype=float)
    gamma = np.asarray(episode.gamma, dtype=float)
    rho_max = np.asarray(episode.rho_max, dtype=float)
    if mm == 0:
        raise ValueError("scene has no subtasks to plot")
    if rho.ndim != 2 or rho.shape[1] != mm or gamma.shape != rho.shape or rho_max.shape != (mm,):
        raise ValueError(
            f"rho_psi/gamma must be (T+1, {mm}) and rho_max ({mm},), "
            f"got {rho.shape}, {gamma.shape}, {rho_max.shape}"
        )
    t = np.arange(rho.shape[0]) * float(episode.dt)
    ncols = 1 if mm == 1 else 2
    nrows = -(-mm // ncols)
    fig = _new_figure((5.0 * ncols, 2.3 * nrows + 0.4))
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
    for i in range(mm):
        ax = axes[i]
        top = np.full_like(t, rho_max[i])
        ax.fill_between(t, gamma[:, i], top, color="C0", alpha=0.12, lw=0)
        ax.plot(t, rho[:, i], color="C3", lw=1.5, label=r"$\rho^{\psi}$")
        ax.plot(t, gamma[:, i], color="C0", lw=1.0, ls="--", label=r"$\gamma$")
        ax.plot(t, top, color="C0", lw=1.0, ls=":", label=r"$\rho^{\max}$")
        ax.set_title(_wrap(scene.subtask_labels[i], 60), fontsize=8)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(scene.subtask_names[i])
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7, loc="lower right")
    for ax in axes[mm:]:
        ax.remove()
    return fig


def _wrap(text: str, width: int) -> str:
    return "\n".join(textwrap.wrap(text, width)) if len(text) > width else text


# --------------------------------------------------------------------------
# run directory
# --------------------------------------------------------------------------
def _iteration_of(path: Path, ep: Episode | None = None) -> int:
    it = ep.metadata.get("iteration") if ep is not None and isinstance(
        ep.metadata, Mapping) else None
    if isinstance(it, (int, np.integer)) and not isinstance(it, bool):
        return int(it)
    m = re.search(r"(\d+)", path.stem)
    return int(m.group(1)) if m else -1


def _load_summary(run_dir: Path) -> dict:
    sp = run_dir / "summary.json"
    if not sp.is_file():
        raise RecordingError(f"{run_dir}: no summary.json; expected a run directory of "
                             f"'stl-pi2 train' or the learner node")
    try:
        return json.loads(sp.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{sp} is not valid JSON: {exc}") from None


def _episode_files(run_dir: Path) -> list[Path]:
    """``run_dir/episodes/*.mcap`` sorted by the iteration in the file name."""
    return sorted((run_dir / "episodes").glob("*.mcap"), key=lambda p: (_iteration_of(p), p.name))


def _try_read(path: Path, samples: bool):
    try:
        return read_episode(path, samples=samples)
    except Exception as exc:  # a damaged file must not prevent the other plots
        warnings.warn(f"skipping unreadable episode {path}: {exc}", RuntimeWarning, stacklevel=3)
        return None


def load_run(run_dir: str | os.PathLike, *,
             samples: bool = True) -> tuple[dict, list[tuple[int, Scene, Episode]]]:
    """Read ``run_dir/summary.json`` and every readable ``run_dir/episodes/*.mcap``.

    Parameters
    ----------
    run_dir : path-like
    samples : bool, optional
        Decode the sample clouds (default True).

    Returns
    -------
    summary : dict
    episodes : list of (iteration, Scene, Episode)
        Sorted by iteration; unreadable files are skipped with a warning.

    Raises
    ------
    RecordingError
        If ``summary.json`` is missing or not valid JSON.
    """
    run_dir = Path(run_dir)
    summary = _load_summary(run_dir)
    episodes = []
    for p in _episode_files(run_dir):
        got = _try_read(p, samples)
        if got is not None:
            episodes.append((_iteration_of(p, got[1]), got[0], got[1]))
    episodes.sort(key=lambda e: e[0])
    return summary, episodes


def _first_readable(paths) -> tuple[Path, Scene, Episode] | None:
    for p in paths:
        got = _try_read(p, False)
        if got is not None:
            return p, got[0], got[1]
    return None


def plot_run(run_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None, *,
             dpi: int = 150) -> list[Path]:
    """Write the run's figures as PNGs (see :data:`PLOT_FILES`).

    Reads only ``run_dir/summary.json`` and ``run_dir/episodes/*.mcap``
    (ordered by the iteration in the file name): trajectories from the first
    and the last readable episode, funnels from the last, the sample cloud
    from the last episode that holds samples.  Unreadable episodes are
    skipped with a ``RuntimeWarning``; without readable episodes only
    ``convergence.png`` is written.

    Parameters
    ----------
    run_dir : path-like
    out_dir : path-like, optional
        Default ``run_dir/plots``.
    dpi : int, optional

    Returns
    -------
    list of pathlib.Path
        The written files.
    """
    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir / "plots"
    summary = _load_summary(run_dir)
    files = _episode_files(run_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs: list[tuple[str, Figure]] = []
    # only the first and the last readable episodes (and one sample cloud) are decoded
    first = _first_readable(files)
    last = _first_readable(reversed(files)) if first is not None else None
    if first is not None:
        (p0, _, ep0), (pN, sceneN, epN) = first, last
        it0, itN = _iteration_of(p0, ep0), _iteration_of(pN, epN)
        final = epN if pN != p0 else None
        figs.append(("trajectories.png", plot_trajectories(
            sceneN, ep0, final, labels=(f"iter {it0}", f"iter {itN}"))))
        scene_s, ep_s = sceneN, epN
        for p in reversed(files):                       # last iteration that recorded samples
            try:
                has = any(t["count"] and t["topic"].startswith("/samples/")
                          for t in inspect(p)["topics"])
            except Exception:
                has = False
            if has and (got := _try_read(p, True)) is not None:
                scene_s, ep_s = got
                break
        figs.append(("samples.png", plot_samples(scene_s, ep_s)))
    figs.append(("convergence.png", plot_convergence(summary)))
    if last is not None and last[1].n_subtasks:
        figs.append(("funnels.png", plot_funnels(last[1], last[2])))
    written = []
    for name, fig in figs:
        path = out / name
        fig.savefig(path, dpi=dpi)
        written.append(path)
    order = {n: i for i, n in enumerate(PLOT_FILES)}
    return sorted(written, key=lambda p: order.get(p.name, len(order)))
