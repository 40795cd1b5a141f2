r"""Unicycle robots: the look-ahead point transformation, and unicycle kinematics for the plant.

A unicycle (differential drive) at axle position ``q = (x, y)`` with heading ``theta`` cannot
move sideways. The point ``p`` at distance ``l`` ahead of the axle can move in any direction:

.. math:: p = q + l \begin{pmatrix}\cos\theta \\ \sin\theta\end{pmatrix}, \qquad
          \dot p = \underbrace{\begin{pmatrix}\cos\theta & -l\sin\theta \\
          \sin\theta & l\cos\theta\end{pmatrix}}_{J(\theta)}
          \begin{pmatrix} v \\ \omega \end{pmatrix}, \qquad
          \det J = l > 0 .

So the single-integrator command ``u`` of the learned policy is applied to ``p``:
``(v, omega) = J(theta)^{-1} u``, that is

.. math:: v = \cos\theta\, u_x + \sin\theta\, u_y, \qquad
          \omega = (-\sin\theta\, u_x + \cos\theta\, u_y) / l .

The robot's limits ``|v| <= v_max``, ``|omega| <= omega_max`` are met by scaling ``(v, omega)``
by one factor ``s = min(1, v_max / |v|, omega_max / |omega|)``: ``p`` then moves with
``s u``, in the commanded direction, only slower (clipping each separately would turn it).

What this means for the funnels: ``p``, not the axle, is the robot's position for the task,
the controller and the monitor, and ``p`` follows the single-integrator dynamics exactly as
long as ``s = 1``, so the PPC guarantees hold for ``p``. The axle is always within ``l`` of
``p``, so a predicate ``h`` that is ``L``-Lipschitz in the robots' positions
(``L = sum_j |w_j|`` for the norm predicates, 1 for a point, 2 for a pair) has
``h(axle) >= h(p) - L l``: a margin of ``L l`` buys the guarantee for the axle. While
``s < 1`` the point is slower than commanded and can leave the funnel.

Symbols
-------
==============  =============  ================================================================
paper / text    code           meaning
==============  =============  ================================================================
``q``           ``x, y``       axle position (metres), the robot's pose
``theta``       ``yaw``        heading (rad), counter-clockwise from the world x axis
``l``           ``l``          look-ahead distance (metres, > 0)
``p``           ``point``      look-ahead point, the robot's position for the task
``v, omega``    ``v, w``       forward speed (m/s) and turn rate (rad/s): ``linear.x``,
                               ``angular.z`` of the robot's ``cmd_vel``
==============  =============  ================================================================
"""

from __future__ import annotations

import math

import numpy as np


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rad) of an orientation quaternion: the rotation about z (ZYX yaw)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_of_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``yaw`` about z."""
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def look_ahead_point(x: float, y: float, yaw: float, l: float) -> np.ndarray:
    """``p = q + l (cos yaw, sin yaw)``, shape (2,); ``l = 0`` gives the axle itself."""
    return np.array([x + l * math.cos(yaw), y + l * math.sin(yaw)])


def axle_of_point(p, yaw: float, l: float) -> np.ndarray:
    """The axle ``q = p - l (cos yaw, sin yaw)`` whose look-ahead point is ``p``."""
    return np.array([p[0] - l * math.cos(yaw), p[1] - l * math.sin(yaw)])


def unicycle_command(u, yaw: float, l: float, v_max: float, w_max: float) -> tuple[float, float]:
    """``(v, omega)`` that move the look-ahead point with velocity ``u`` (or slower, see above).

    Parameters
    ----------
    u : (2,) array_like
        Single-integrator command for the look-ahead point (m/s, world frame).
    yaw : float
        Heading (rad).
    l : float
        Look-ahead distance (m, > 0).
    v_max, w_max : float
        Speed limits (m/s, rad/s, > 0).

    Returns
    -------
    v, omega : float
    """
    c, s = math.cos(yaw), math.sin(yaw)
    ux, uy = float(u[0]), float(u[1])
    v = c * ux + s * uy
    w = (-s * ux + c * uy) / l
    scale = 1.0
    if abs(v) > v_max:
        scale = v_max / abs(v)
    if abs(w) * scale > w_max:
        scale = w_max / abs(w)
    return v * scale, w * scale


def point_velocity(v: float, w: float, yaw: float, l: float) -> np.ndarray:
    """``J(theta) (v, omega)``, shape (2,): the velocity of the look-ahead point (world frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v - l * s * w, s * v + l * c * w])


def world_to_body(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """A world-frame velocity in the frame of a robot with heading ``yaw`` (REP 103 base frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def body_to_world(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """The inverse of ``world_to_body``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx - s * vy, s * vx + c * vy


def unicycle_step(x: float, y: float, yaw: float, v: float, w: float, dt: float,
                  noise=(0.0, 0.0)) -> tuple[float, float, float]:
    r"""One Euler step of the unicycle, a velocity disturbance on the axle (docs/decisions.md §5).

    .. math:: q_{t+1} = q_t + \Delta t\,(v (\cos\theta_t, \sin\theta_t) + w_t), \qquad
              \theta_{t+1} = \theta_t + \Delta t\,\omega
    """
    return (x + dt * (v * math.cos(yaw) + noise[0]),
            y + dt * (v * math.sin(yaw) + noise[1]),
            yaw + dt * w)
