"""The scenario format.

YAML 1.2 files (``yaml12``), checks of their values (``checks``) and the frozen ``Scenario``
they load into (``loader``).
"""

from .loader import Scenario, load_scenario

__all__ = ["Scenario", "load_scenario"]
