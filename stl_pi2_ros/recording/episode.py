"""The episode data model (``Disc``, ``Scene``, ``Episode``), plain data: no MCAP, no ROS.

Also the recording policy, and the episode file naming and time grid.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any, Mapping

import numpy as np

from ..scenario import checks
from ..errors import ConfigError


#: Identifier of the episode file format, stored in ``/episode/info``.
FORMAT = "stl_pi2_ros.episode/1"
#: What a disc stands for; ``messages.DISC_RGBA`` gives each its colour.
DISC_KINDS = ("goal", "obstacle", "region")


@dataclass(frozen=True)
class Disc:
    """A circle drawn in the scene.

    Parameters
    ----------
    center : tuple of float
        ``(x, y)`` centre [m].
    radius : float
        Radius [m], positive.
    kind : str
        ``'goal'``, ``'obstacle'`` or ``'region'``.
    label : str
        Text shown next to the disc.
    """

    center: tuple[float, float]
    radius: float
    kind: str
    label: str

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in np.asarray(self.center, dtype=float).reshape(-1))
        if len(c) != 2:
            raise ConfigError(f"Disc.center must have 2 coordinates, got {self.center!r}")
        r = checks.radius(self.radius, "Disc.radius")     # the scenario's rule
        if self.kind not in DISC_KINDS:
            raise ConfigError(f"Disc.kind must be one of {DISC_KINDS}, got {self.kind!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)
        object.__setattr__(self, "label", str(self.label))


@dataclass(frozen=True)
class Scene:
    """Static description of a scenario used for drawing.

    Parameters
    ----------
    robot_names : tuple of str
        Robot names, used as topic namespaces; robot ``i``'s position is
        ``x[..., 2i:2i+2]``.
    discs : tuple of Disc
        Goal, obstacle and region circles.
    links : tuple of tuple of int
        Formation links between robot indices.
    subtask_labels : tuple of str
        STL string of each subtask ``phi_1..phi_M``.
    task_label : str
        STL string of the whole task.
    subtask_names : tuple of str, optional
        Name of each subtask (the scenario's ``name:`` keys), used in topic names
        ``/stl/<name>/funnel``; default ``phi1 .. phiM``.
    """

    robot_names: tuple[str, ...]
    discs: tuple[Disc, ...]
    links: tuple[tuple[int, int], ...]
    subtask_labels: tuple[str, ...]
    task_label: str
    subtask_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        names = tuple(str(r) for r in self.robot_names)
        if not names:
            raise ConfigError("Scene.robot_names must not be empty")
        for name in names:
            if not _is_ros_token(name):
                raise ConfigError(
                    f"robot name {name!r} is not a valid ROS name token "
                    "(letters, digits, '_', not starting with a digit)"
                )
        if len(set(names)) != len(names):
            raise ConfigError(f"Scene.robot_names must be unique, got {names!r}")
        discs = tuple(self.discs)
        for d in discs:
            if not isinstance(d, Disc):
                raise ConfigError(f"Scene.discs must hold Disc objects, got {type(d).__name__}")
        links = []
        for link in self.links:
            a, b = (int(v) for v in link)
            if not (0 <= a < len(names) and 0 <= b < len(names)) or a == b:
                raise ConfigError(
                    f"Scene.links entry {link!r} is not a pair of distinct robot indices")
            links.append((a, b))
        object.__setattr__(self, "robot_names", names)
        object.__setattr__(self, "discs", discs)
        object.__setattr__(self, "links", tuple(links))
        object.__setattr__(self, "subtask_labels", tuple(str(s) for s in self.subtask_labels))
        object.__setattr__(self, "task_label", str(self.task_label))
        subs = tuple(str(s) for s in self.subtask_names) or tuple(
            f"phi{i + 1}" for i in range(len(self.subtask_labels)))
        if len(subs) != len(self.subtask_labels) or len(set(subs)) != len(subs):
            raise ConfigError(f"Scene.subtask_names {subs!r}: expected one distinct name per "
                              f"subtask ({len(self.subtask_labels)})")
        for name in subs:
            if not _is_ros_token(name):
                raise ConfigError(f"subtask name {name!r} is not a valid ROS name token "
                                  "(letters, digits, '_', not starting with a digit)")
        object.__setattr__(self, "subtask_names", subs)

    @property
    def n_robots(self) -> int:
        """Number of robots ``R``."""
        return len(self.robot_names)

    @property
    def n_subtasks(self) -> int:
        """Number of subtasks ``M``."""
        return len(self.subtask_labels)

    def to_dict(self) -> dict:
        """JSON-serialisable representation (inverse of :meth:`from_dict`)."""
        return {
            "robot_names": list(self.robot_names),
            "discs": [
                {"center": list(d.center), "radius": d.radius, "kind": d.kind, "label": d.label}
                for d in self.discs
            ],
            "links": [list(link) for link in self.links],
            "subtask_labels": list(self.subtask_labels),
            "subtask_names": list(self.subtask_names),
            "task_label": self.task_label,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Scene":
        """Build a scene from :meth:`to_dict` output."""
        return cls(
            robot_names=tuple(data["robot_names"]),
            discs=tuple(
                Disc(tuple(d["center"]), d["radius"], d["kind"], d.get("label", ""))
                for d in data.get("discs", ())
            ),
            links=tuple(tuple(link) for link in data.get("links", ())),
            subtask_labels=tuple(data.get("subtask_labels", ())),
            task_label=data.get("task_label", ""),
            subtask_names=tuple(data.get("subtask_names", ())),
        )


@dataclass(frozen=True)
class Episode:
    """One recorded rollout (arrays are ``float64``).

    Parameters
    ----------
    dt : float
        Seconds per step.
    x : numpy.ndarray, shape (T+1, n)
        States of the recorded (mean-policy) rollout, ``n = 2 R``.
    u : numpy.ndarray, shape (T, n)
        Commands applied at steps ``0..T-1``.
    rho_psi : numpy.ndarray, shape (T+1, M)
        Per-time robustness of each subtask's non-temporal formula.
    gamma : numpy.ndarray, shape (T+1, M)
        Lower funnel edge.
    rho_max : numpy.ndarray, shape (M,)
        Upper funnel edge.
    samples_x : numpy.ndarray, shape (N, T_s, n), or None
        The iteration's sampled rollouts (``T_s = T + 1`` when written; after
        :func:`read_episode` the time axis is :func:`sample_indices`).
    metadata : dict
        JSON-serialisable: scenario, stl, seed, iteration, cost, robustness,
        lam, base_law, version, ...
    """

    dt: float
    x: np.ndarray
    u: np.ndarray
    rho_psi: np.ndarray
    gamma: np.ndarray
    rho_max: np.ndarray
    samples_x: np.ndarray | None
    metadata: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return int(np.shape(self.x)[0]) - 1

    @property
    def t(self) -> np.ndarray:
        """Sample times ``k dt`` [s], shape ``(T+1,)``."""
        return np.arange(np.shape(self.x)[0]) * float(self.dt)


def _is_ros_token(name: str) -> bool:
    return (bool(name) and name.isascii() and not name[0].isdigit()
            and all(c.isalnum() or c == "_" for c in name))


# --------------------------------------------------------------------------
# policy and naming
# --------------------------------------------------------------------------
def should_record(iteration: int, total_iterations: int, every: int = 10) -> bool:
    """Whether the policy of iteration ``iteration`` is recorded.

    Iterations are numbered like the training history: ``0`` is the initial
    policy (the base law alone, ``theta = 0``) and ``total_iterations = K`` is
    the final policy after ``K`` PI^2 updates, so there are ``K + 1``
    candidates ``0..K``.  Iterations ``0`` and ``K`` are always recorded, plus
    every ``every``-th one (``iteration % every == 0``).  ``every = 0``
    records only the first and the final iteration, ``every = 1`` all.

    Parameters
    ----------
    iteration : int
        ``0 <= iteration <= total_iterations``.
    total_iterations : int
        Number of PI^2 updates ``K >= 0`` (index of the final iteration).
    every : int, optional
        Recording period, ``>= 0`` (default 10).

    Returns
    -------
    bool

    Raises
    ------
    ConfigError
        If an argument is not an integer or out of range.

    Examples
    --------
    >>> [k for k in range(51) if should_record(k, 50, 10)]
    [0, 10, 20, 30, 40, 50]
    >>> [k for k in range(8) if should_record(k, 7, 3)]
    [0, 3, 6, 7]
    """
    iteration = _as_int(iteration, "iteration")
    total_iterations = _as_int(total_iterations, "total_iterations")
    every = _as_int(every, "every")
    if total_iterations < 0:
        raise ConfigError(f"total_iterations must be >= 0, got {total_iterations}")
    if not 0 <= iteration <= total_iterations:
        raise ConfigError(f"iteration must be in [0, {total_iterations}], got {iteration}")
    if every < 0:
        raise ConfigError(f"every must be >= 0, got {every}")
    if iteration == 0 or iteration == total_iterations:
        return True
    return every > 0 and iteration % every == 0


def episode_path(run_dir: str | os.PathLike, iteration: int) -> FsPath:
    """Path of iteration ``iteration``'s episode: ``run_dir/episodes/iter_{k:03d}.mcap``.

    Raises
    ------
    ConfigError
        If ``iteration`` is negative or not an integer.
    """
    iteration = _as_int(iteration, "iteration")
    if iteration < 0:
        raise ConfigError(f"iteration must be >= 0, got {iteration}")
    return FsPath(run_dir) / "episodes" / f"iter_{iteration:03d}.mcap"


def _as_int(value: Any, name: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    return int(value)


def stamp_ns(k: int, dt: float) -> int:
    """Sim time of sample ``k`` in integer nanoseconds, ``round(k dt 1e9)``."""
    return int(round(int(k) * float(dt) * 1e9))


def sample_indices(n_steps: int, stride: int) -> np.ndarray:
    """Time indices kept for a sample rollout: ``0, s, 2s, ...`` plus ``n_steps``.

    Parameters
    ----------
    n_steps : int
        Number of steps ``T`` (``T + 1`` samples).
    stride : int
        Subsampling stride ``s >= 1``.

    Returns
    -------
    numpy.ndarray of int
    """
    n_steps, stride = _as_int(n_steps, "n_steps"), _as_int(stride, "stride")
    if n_steps < 0:
        raise ConfigError(f"n_steps must be >= 0, got {n_steps}")
    if stride < 1:
        raise ConfigError(f"stride must be >= 1, got {stride}")
    idx = np.arange(0, n_steps + 1, stride)
    if idx[-1] != n_steps:
        idx = np.append(idx, n_steps)
    return idx
