"""PPC-guided PI^2 policy improvement for signal temporal logic tasks (core, no ROS).

Public API: ``load_scenario``, ``Scenario``, ``train``, ``TrainResult``, ``Trainer``, ``evaluate``.
"""

from ._version import __version__  # noqa: E402
from .errors import ConfigError, ShapeError  # noqa: E402
from .scenario.loader import Scenario, load_scenario  # noqa: E402
from .training.runner import TrainResult, Trainer, evaluate, train  # noqa: E402

__all__ = ["ConfigError", "ShapeError", "Scenario", "load_scenario", "TrainResult", "Trainer",
           "evaluate", "train", "__version__"]
