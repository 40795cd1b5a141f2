"""Deployment conditions: latency, velocity noise and start errors a policy must hold under.

A learned policy is optimised for one start state, no delay and (without noise) one rollout;
deployed robots start a few centimetres off, answer late and are noisy. ``Conditions`` names
those three disturbances (a scenario's ``deployment:`` section, ``stl-pi2 evaluate
--latency/--noise/--start-offset``) and draws them:

=================  =================  ===========================================================
symbol             code               meaning
=================  =================  ===========================================================
``d``              ``latency``        seconds (a whole number ``d = latency / dt`` of steps): the
                                      command of step ``k`` is computed from the state of step
                                      ``k - d``, ``u_k = sat(u_hat(x_max(k-d, 0), k) + k_k)``
``sigma_w``        ``noise_std``      velocity noise std (m/s), one value or one per robot: each
                                      step moves robot ``i`` by ``dt w``, ``w ~ N(0, sigma_i^2 I)``
``R_0``            ``start_offset``   metres: each robot's start is ``p_i(0) + r (cos a, sin a)``
                                      with ``r = R_0 sqrt(U)``, ``a = 2 pi V``, ``U, V ~ U[0, 1)``,
                                      uniform in the area of the disc of radius ``R_0``
=================  =================  ===========================================================

The steps before ``d`` use the start state (a controller that has not yet heard anything newer
acts on where the robot was put). Latency acts on the state the *base law* sees; the
feedforward ``k_k`` is time-indexed and unaffected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

#: the keys of a scenario's ``deployment:`` section (and of ``conditions`` in JSON files)
KEYS = ("latency", "noise_std", "start_offset")


def _real(v) -> bool:
    return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and math.isfinite(v))


@dataclass(frozen=True)
class Conditions:
    """Latency, velocity noise and start offset of a deployment (see the module table).

    Parameters
    ----------
    latency : float
        Seconds, >= 0; a whole number of steps of the scenario it is used with
        (``latency_steps``).
    noise_std : float or tuple of float
        Velocity noise std in m/s, >= 0: one for every robot or one per robot.
    start_offset : float
        Radius in metres, >= 0, of the disc each robot's start is drawn in.
    """

    latency: float = 0.0
    noise_std: float | tuple = 0.0
    start_offset: float = 0.0

    def __post_init__(self):
        for key in ("latency", "start_offset"):
            v = getattr(self, key)
            if not (_real(v) and v >= 0):
                raise ConfigError(f"deployment.{key} = {v!r}: expected a finite number >= 0")
            object.__setattr__(self, key, float(v))
        s = self.noise_std
        if isinstance(s, (list, tuple, np.ndarray)):
            if len(s) == 0 or not all(_real(v) and v >= 0 for v in s):
                raise ConfigError(f"deployment.noise_std = {list(s)!r}: expected a finite number "
                                  f">= 0 or one per robot")
            object.__setattr__(self, "noise_std", tuple(float(v) for v in s))
        elif _real(s) and s >= 0:
            object.__setattr__(self, "noise_std", float(s))
        else:
            raise ConfigError(f"deployment.noise_std = {s!r}: expected a finite number >= 0 or "
                              f"one per robot")

    # ----- resolved against a scenario --------------------------------------------------------
    def latency_steps(self, dt: float) -> int:
        """``d = latency / dt``; ``ConfigError`` unless it is a whole number of steps."""
        d = int(round(self.latency / dt))
        if abs(d * dt - self.latency) > 1e-9 * max(1.0, self.latency):
            raise ConfigError(f"deployment.latency = {self.latency!r} s: expected a whole number "
                              f"of steps dt = {dt} s (e.g. {max(d, 1) * dt:g})")
        return d

    def noise_per_robot(self, R: int) -> np.ndarray:
        """``sigma_i`` of each of ``R`` robots, ``(R,)``; ``ConfigError`` for a wrong count."""
        if isinstance(self.noise_std, tuple):
            if len(self.noise_std) != R:
                raise ConfigError(f"deployment.noise_std = {list(self.noise_std)!r}: expected one "
                                  f"number or {R} numbers (one per robot)")
            return np.array(self.noise_std)
        return np.full(R, self.noise_std)

    def check(self, dt: float, R: int) -> "Conditions":
        """Validate against a scenario's step and robot count; returns ``self``."""
        self.latency_steps(dt)
        self.noise_per_robot(R)
        return self

    @property
    def nominal(self) -> bool:
        """No latency, no noise and no offset: the conditions of training."""
        return (self.latency == 0 and self.start_offset == 0
                and not np.any(np.asarray(self.noise_std) > 0))

    def as_dict(self) -> dict:
        """``{latency, noise_std, start_offset}`` for JSON (``noise_std`` a number or a list)."""
        s = self.noise_std
        return {"latency": self.latency, "noise_std": list(s) if isinstance(s, tuple) else s,
                "start_offset": self.start_offset}

    @classmethod
    def from_dict(cls, d, *, default_noise=0.0) -> "Conditions":
        """From a ``deployment:`` mapping; unknown keys are refused, missing ones default to 0
        (``noise_std``: ``default_noise``, the scenario's process noise).
        """
        if not isinstance(d, dict):
            raise ConfigError(f"deployment = {d!r}: expected a mapping with keys {list(KEYS)}")
        unknown = sorted(set(d) - set(KEYS))
        if unknown:
            raise ConfigError(f"deployment: unknown key(s) {unknown}; allowed: {sorted(KEYS)}")
        return cls(latency=d.get("latency", 0.0), noise_std=d.get("noise_std", default_noise),
                   start_offset=d.get("start_offset", 0.0))

    # ----- draws --------------------------------------------------------------------------------
    def offsets(self, rng: np.random.Generator, runs: int, R: int) -> np.ndarray:
        """Start offsets ``(runs, 2R)`` (``[dx_1, dy_1, dx_2, ...]``), uniform in each disc.

        Draws ``U = rng.random((runs, R))`` then ``V = rng.random((runs, R))``; zeros (and no
        draw) when ``start_offset`` is 0.
        """
        if self.start_offset == 0:
            return np.zeros((runs, 2 * R))
        return disc_offsets(rng, runs, R, self.start_offset)

    def noise(self, rng: np.random.Generator, runs: int, T: int, R: int) -> np.ndarray | None:
        """Velocity noise ``(runs, T, 2R)``: ``rng.standard_normal((runs, T, 2R)) * sigma``.

        The call and scaling of ``Scenario.noise``, so the same generator gives the same
        numbers; None (and no draw) without noise.
        """
        std = self.noise_per_robot(R)
        if not np.any(std > 0):
            return None
        return rng.standard_normal((runs, T, 2 * R)) * np.repeat(std, 2)


def disc_offsets(rng: np.random.Generator, runs: int, R: int, radius: float) -> np.ndarray:
    r"""Points uniform in the area of a disc of ``radius``, one per robot and run, ``(runs, 2R)``.

    .. math:: r = R_0 \sqrt{U}, \quad a = 2\pi V, \quad (dx, dy) = r (\cos a, \sin a)

    (``P(r <= s) = s^2 / R_0^2``, the share of the area within ``s``).
    """
    U = rng.random((runs, R))
    V = rng.random((runs, R))
    r = radius * np.sqrt(U)
    a = 2.0 * np.pi * V
    out = np.empty((runs, R, 2))
    out[..., 0] = r * np.cos(a)
    out[..., 1] = r * np.sin(a)
    return out.reshape(runs, 2 * R)
