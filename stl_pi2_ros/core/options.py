"""The named choices of a run: each ``PI2Config`` option and ``learning``, as string Enums.

One class per setting, in this module (new settings follow the same pattern): a member *is*
its string (``class X(str, Enum)``), so ``X.A == "a"``, JSON and YAML writers write ``"a"``,
and ``summary.json``, the launch arguments and the scenario files keep their values. What the
Enum adds is that a typo is an error where the value enters (``Option.parse``, one line naming
the key, the value and the choices) and that code compares against members, not literals.

``str()``, ``format()`` and ``repr()`` give the plain value (``'per_robot'``), so messages,
f-strings and ``protocol.scenario_fingerprint`` (a ``repr`` of the settings) are what they were
with plain strings: two nodes of different versions still agree on a fingerprint.
"""

from __future__ import annotations

from enum import Enum

from ..errors import ConfigError


class Option(str, Enum):
    """Base of the option Enums (no members of its own)."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    def __repr__(self) -> str:
        return repr(self.value)

    @classmethod
    def choices(cls) -> list[str]:
        """Return the values, in definition order."""
        return [m.value for m in cls]

    @classmethod
    def expected(cls) -> str:
        """Return the choices as an error message lists them: ``'a', 'b' or 'c'``."""
        quoted = [repr(v) for v in cls.choices()]
        return quoted[0] if len(quoted) == 1 else f"{', '.join(quoted[:-1])} or {quoted[-1]}"

    @classmethod
    def parse(cls, value, key: str):
        """Return the member whose value is ``value`` (a member or its string).

        Raises
        ------
        ConfigError
            ``"<key> = <value!r>: expected 'a' or 'b'"`` for anything else (a typo, a bool
            that YAML 1.1 would have made of ``off``, a number).
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, str) and not isinstance(value, Enum):
            try:
                return cls(value)
            except ValueError:
                pass
        raise ConfigError(f"{key} = {value!r}: expected {cls.expected()}")


class LamSchedule(Option):
    """``pi2.lam.schedule``: how the penalty weight ``lam`` moves over the iterations."""

    LOG = "log"
    LINEAR = "linear"
    DUAL = "dual"            # driven by the constraint (core/adapt.py)


class CovCenter(Option):
    """``pi2.cov_center``: the point the covariance update is centred on."""

    NEW = "new"              # theta^(k)
    OLD = "old"              # theta_hat^(k-1), where the samples were drawn


class SampleCov(Option):
    """``pi2.sample_cov``: the covariance the samples are drawn with."""

    CURRENT = "current"      # C^(k-1)
    INITIAL = "initial"      # C^(0), as Algorithm 1 literally writes


class CovStructure(Option):
    """``pi2.cov_structure``: one (m, m) covariance per step, or a (2, 2) block per robot."""

    FULL = "full"
    PER_ROBOT = "per_robot"


class Weighting(Option):
    """``pi2.weighting``: one weight per sample, or per sample and time step (cost-to-go)."""

    TRAJECTORY = "trajectory"
    PER_STEP = "per_step"
    PER_ROBOT = "per_robot"      # each robot's block by its own weights (cov_structure per_robot)


class Temperature(Option):
    """``pi2.temperature``: ``h`` fixed, or set for an effective sample size."""

    FIXED = "fixed"
    ESS = "ess"


class FunnelAdapt(Option):
    """``pi2.funnel_adapt``: whether the funnels slide during training."""

    OFF = "off"
    SHIFT = "shift"


class TrainUnder(Option):
    """``pi2.train_under``: the rollouts of training as the scenario says, or as deployed."""

    NOMINAL = "nominal"
    DEPLOYMENT = "deployment"


class Learning(Option):
    """``learning``: where PI^2's samples live (``training/runner.py``)."""

    CENTRAL = "central"      # the trainer samples and updates every robot's parameters
    ROBOTS = "robots"        # each robot's controller owns its exploration block


#: ``PI2Config`` field -> its Enum (what ``PI2Config.__post_init__`` parses).
PI2_OPTIONS = {
    "lam_schedule": LamSchedule,
    "cov_center": CovCenter,
    "sample_cov": SampleCov,
    "cov_structure": CovStructure,
    "weighting": Weighting,
    "temperature": Temperature,
    "funnel_adapt": FunnelAdapt,
    "train_under": TrainUnder,
}

__all__ = ["Option", "LamSchedule", "CovCenter", "SampleCov", "CovStructure", "Weighting",
           "Temperature", "FunnelAdapt", "TrainUnder", "Learning", "PI2_OPTIONS"]
