"""Predicates and their conjunctions (the non-temporal part ``psi``); see ``core.stl``."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...errors import ConfigError, ShapeError


#: predicate kinds, as integer codes used by the compiled kernels
NORM_LE, NORM_GE, LINEAR = 0, 1, 2
_KIND_CODE = {"norm_le": NORM_LE, "norm_ge": NORM_GE, "linear": LINEAR}


def _num(v: float) -> str:
    """Format a number for STL strings: ``2.0``, ``4.2``, ``0.1``, ``inf``."""
    v = float(v)
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def _time(v: float) -> str:
    """Format a time bound: ``0``, ``7``, ``2.5``, ``inf``."""
    v = float(v)
    if math.isinf(v):
        return "inf"
    return f"{v:g}"


@dataclass(frozen=True)
class Predicate:
    """An affine-in-``v`` predicate ``h(x) >= 0``; see the module docstring.

    Parameters
    ----------
    kind : {'norm_le', 'norm_ge', 'linear'}
    weights : tuple of float, length R
        ``w_j`` of ``v = sum_j w_j p_j - c``.
    center : (float, float)
        ``c`` (metres).
    radius : float
        ``r`` (metres); for ``linear`` the offset.
    normal : (float, float)
        ``a``, only for ``linear``.
    text : str
        The STL string of the predicate, e.g. ``|p1 - (2.0, 4.2)| <= 0.1``.
    """

    kind: str
    weights: tuple[float, ...]
    center: tuple[float, float]
    radius: float
    text: str
    normal: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if self.kind not in _KIND_CODE:
            raise ConfigError(f"predicate kind {self.kind!r} is not one of {sorted(_KIND_CODE)}")
        if not all(math.isfinite(w) for w in self.weights):
            raise ConfigError(f"predicate {self.text!r}: weights must be finite")

    @property
    def code(self) -> int:
        return _KIND_CODE[self.kind]

    @property
    def n_robots(self) -> int:
        return len(self.weights)

    # ----- constructors, one per shape of the vocabulary -----------------------------------
    @staticmethod
    def _w(n_robots: int, coeffs: dict[int, float]) -> tuple[float, ...]:
        w = [0.0] * n_robots
        for i, c in coeffs.items():
            w[i] += c
        return tuple(w)

    @classmethod
    def near_point(cls, robot: int, center, radius: float, n_robots: int, *, within=True):
        """``|p_robot - c| <= r`` (``within``) or ``>= r``; ``robot`` is 0-based."""
        c = (float(center[0]), float(center[1]))
        op = "<=" if within else ">="
        text = f"|p{robot + 1} - ({_num(c[0])}, {_num(c[1])})| {op} {_num(radius)}"
        return cls("norm_le" if within else "norm_ge", cls._w(n_robots, {robot: 1.0}), c,
                   float(radius), text)

    @classmethod
    def pair_distance(cls, i: int, j: int, distance: float, n_robots: int, *, at_most=True):
        """``|p_i - p_j| <= d`` (``at_most``) or ``>= d``; 0-based robots."""
        if i == j:
            raise ConfigError(f"a pair distance needs two different robots, got {i + 1} twice")
        op = "<=" if at_most else ">="
        text = f"|p{i + 1} - p{j + 1}| {op} {_num(distance)}"
        return cls("norm_le" if at_most else "norm_ge", cls._w(n_robots, {i: 1.0, j: -1.0}),
                   (0.0, 0.0), float(distance), text)

    @classmethod
    def near_centroid(cls, robot: int, others, radius: float, n_robots: int, *, within=True):
        """``|p_robot - mean(p_others)| <= r`` (``within``) or ``>= r``; 0-based robots."""
        others = [int(o) for o in others]
        if not others or robot in others or len(set(others)) != len(others):
            raise ConfigError(
                f"centroid predicate: 'others' must be distinct robots other than {robot + 1}, "
                f"got {[o + 1 for o in others]}")
        coeffs = {robot: 1.0}
        for o in others:
            coeffs[o] = -1.0 / len(others)
        op = "<=" if within else ">="
        names = " + ".join(f"p{o + 1}" for o in others)
        cen = f"({names})/{len(others)}" if len(others) > 1 else names
        text = f"|p{robot + 1} - {cen}| {op} {_num(radius)}"
        return cls("norm_le" if within else "norm_ge", cls._w(n_robots, coeffs), (0.0, 0.0),
                   float(radius), text)

    @classmethod
    def halfplane(cls, robot: int, normal, offset: float, n_robots: int):
        """Build the half-plane predicate ``a . p_robot >= offset`` (0-based robot)."""
        a = (float(normal[0]), float(normal[1]))
        if a == (0.0, 0.0):
            raise ConfigError("half-plane normal must not be (0, 0)")
        text = f"{_num(a[0])}*p{robot + 1}.x + {_num(a[1])}*p{robot + 1}.y >= {_num(offset)}"
        return cls("linear", cls._w(n_robots, {robot: 1.0}), (0.0, 0.0), float(offset), text,
                   normal=a)

    # ----- evaluation ----------------------------------------------------------------------
    def _v(self, x: np.ndarray) -> np.ndarray:
        p = x.reshape(x.shape[:-1] + (self.n_robots, 2))
        return np.einsum("...jk,j->...k", p, np.asarray(self.weights)) - np.asarray(self.center)

    def h(self, x: np.ndarray) -> np.ndarray:
        """Predicate value for states ``x`` of shape ``(..., n)``; returns ``(...)``."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1] != 2 * self.n_robots:
            raise ShapeError(f"expected states with {2 * self.n_robots} columns, got {x.shape}")
        v = self._v(x)
        if self.kind == "linear":
            return v @ np.asarray(self.normal) - self.radius
        d = np.sqrt(np.sum(v * v, axis=-1))
        return self.radius - d if self.kind == "norm_le" else d - self.radius

    def grad(self, x: np.ndarray) -> np.ndarray:
        """Analytic gradient ``dh/dx`` of shape ``(..., n)``."""
        x = np.asarray(x, dtype=float)
        v = self._v(x)
        if self.kind == "linear":
            dv = np.broadcast_to(np.asarray(self.normal), v.shape)
        else:
            d = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
            unit = np.divide(v, d, out=np.zeros_like(v), where=d > 0)
            dv = -unit if self.kind == "norm_le" else unit
        g = np.asarray(self.weights)[:, None] * dv[..., None, :]
        return g.reshape(x.shape)


@dataclass(frozen=True)
class Conjunction:
    """A non-temporal formula ``psi = mu_1 and … and mu_P``."""

    predicates: tuple[Predicate, ...]

    def __post_init__(self):
        if not self.predicates:
            raise ConfigError("a non-temporal formula needs at least one predicate")
        if len({p.n_robots for p in self.predicates}) != 1:
            raise ConfigError("all predicates of a formula must refer to the same robot count")

    @property
    def text(self) -> str:
        return " & ".join(f"({p.text})" for p in self.predicates)

    def robustness(self, x: np.ndarray) -> np.ndarray:
        """Exact robustness ``min_j h_j(x)``, shape ``x.shape[:-1]``."""
        return np.min(np.stack([p.h(x) for p in self.predicates]), axis=0)

    def smooth(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""Smooth under-approximation and its gradient.

        .. math:: \tilde\rho = -\ln \sum_j e^{-h_j(x)}, \qquad
                  \nabla\tilde\rho = \sum_j \mathrm{softmax}(-h)_j \nabla h_j

        Returns ``(rho, grad)`` with shapes ``(...)`` and ``(..., n)``. A single predicate
        returns ``h`` itself.
        """
        h = np.stack([p.h(x) for p in self.predicates])          # (P, ...)
        g = np.stack([p.grad(x) for p in self.predicates])       # (P, ..., n)
        if len(self.predicates) == 1:
            return h[0], g[0]
        return smooth_min(h, g)


def smooth_min(h: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``-ln sum_j exp(-h_j)`` over axis 0 and its gradient from the parts' gradients ``g``.

    Computed stably as ``m - ln sum_j exp(-(h_j - m))`` with ``m = min_j h_j``.
    """
    m = np.min(h, axis=0)
    e = np.exp(-(h - m))
    s = np.sum(e, axis=0)
    rho = m - np.log(s)
    wts = e / s
    return rho, np.sum(wts[..., None] * g, axis=0)
