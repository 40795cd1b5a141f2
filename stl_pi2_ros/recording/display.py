"""The display of a rollout: each robot's pose with its heading, and its path so far.

One implementation for the recorded episodes (``writer.EpisodeWriter``) and the live topics
of the simulator node, so that both show the same thing:

* a pose is the robot's position ``(x, y, 0)``; its orientation is the yaw of the robot's
  command ``u_k`` (heading along the commanded velocity), held from the previous step when
  ``|u_k| < 1e-12`` or at ``k = T`` (no command), and the identity before any non-zero
  command. The heading is updated at *every* step, also where no pose is published;
* a path is the poses ``0..k`` of every step so far, decimated to at most
  ``path_max_poses + 1`` poses with the smallest integer stride that fits, always keeping the
  newest pose;
* poses and paths are published every ``pose_every`` / ``path_every`` steps and at the last
  one (``due``), as a stream (RELIABLE, VOLATILE, KEEP_LAST 10), never latched.

Messages are built by the caller (CDR bytes, ``cdr``, in the writer; rclpy messages in the
node) from the plain ``Pose2D`` records kept here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: A command shorter than this (m/s) keeps the previous heading.
MIN_SPEED = 1e-12
#: Default bound of a path's length: at most this many poses plus the newest.
PATH_MAX_POSES = 250


@dataclass(frozen=True)
class Pose2D:
    """One displayed pose: stamp (ns), position (m) and yaw (rad, None: identity)."""

    t_ns: int
    x: float
    y: float
    yaw: float | None

    @property
    def quaternion(self) -> tuple[float, float, float, float]:
        """``(x, y, z, w)`` of a rotation by ``yaw`` about z; the identity for None."""
        if self.yaw is None:
            return (0.0, 0.0, 0.0, 1.0)
        return (0.0, 0.0, math.sin(0.5 * self.yaw), math.cos(0.5 * self.yaw))


def due(k: int, every: int, last: bool = False) -> bool:
    """Whether step ``k`` is published with period ``every`` (0: only the ``last`` step)."""
    return last or (every > 0 and k % every == 0)


def decimate(n: int, max_poses: int) -> range | list[int]:
    """Indices of ``0..n-1`` kept in a path of at most ``max_poses + 1`` poses."""
    if n <= max_poses:
        return range(n)
    s = -(-n // max_poses)
    idx = list(range(0, n, s))
    if idx[-1] != n - 1:
        idx.append(n - 1)
    return idx


class DisplayTrack:
    """Headings and paths of ``n_robots`` robots along one rollout.

    Call ``add`` at every step ``k = 0, 1, ...`` with the state ``x_k (2R,)`` and the command
    ``u_k (2R,)`` (None at the last sample); ``path(i)`` is robot ``i``'s decimated path.
    """

    def __init__(self, n_robots: int, path_max_poses: int = PATH_MAX_POSES):
        self.n_robots = int(n_robots)
        self.path_max_poses = int(path_max_poses)
        self.reset()

    def reset(self) -> None:
        """Forget the rollout (a new one starts)."""
        self.yaw: list[float | None] = [None] * self.n_robots
        self.poses: list[list[Pose2D]] = [[] for _ in range(self.n_robots)]

    def add(self, t_ns: int, x_k, u_k) -> list[Pose2D]:
        """Add step ``k``'s poses (one per robot), stamped ``t_ns``; return them."""
        out = []
        for i in range(self.n_robots):
            if u_k is not None:
                ux, uy = float(u_k[2 * i]), float(u_k[2 * i + 1])
                if math.hypot(ux, uy) >= MIN_SPEED:
                    self.yaw[i] = math.atan2(uy, ux)
            pose = Pose2D(int(t_ns), float(x_k[2 * i]), float(x_k[2 * i + 1]), self.yaw[i])
            self.poses[i].append(pose)
            out.append(pose)
        return out

    def path_indices(self, i: int) -> range | list[int]:
        """Indices into ``poses[i]`` of robot ``i``'s decimated path."""
        return decimate(len(self.poses[i]), self.path_max_poses)

    def path(self, i: int) -> list[Pose2D]:
        """Robot ``i``'s path so far, decimated (see the module docstring)."""
        poses = self.poses[i]
        return [poses[j] for j in self.path_indices(i)]
