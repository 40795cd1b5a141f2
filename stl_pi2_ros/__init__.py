"""PPC-guided PI^2 policy improvement for signal temporal logic tasks (core, no ROS).

Public API: ``load_scenario``, ``Scenario``, ``train``, ``TrainResult``, ``Trainer``, ``evaluate``.
"""

__version__ = "0.1.0"

from .errors import ConfigError, ShapeError  # noqa: E402
from .scenario import Scenario, load_scenario  # noqa: E402
from .runner import TrainResult, Trainer, evaluate, train  # noqa: E402

__all__ = ["ConfigError", "ShapeError", "Scenario", "load_scenario", "TrainResult", "Trainer",
           "evaluate", "train", "__version__"]
