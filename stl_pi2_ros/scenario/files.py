"""Where the package's ``config/`` is, and the one resolution of a file argument (no rclpy).

The nodes' ``scenario`` parameter, the launch files' ``scenario:=`` and ``params_file:=`` and
the experiments' shipped scenarios all resolve here, so that a name means the same file to
each of them. ``config/`` is the one shipped with the code being run: the source tree's (a
checkout, ``pip install -e .``), else the installed share directory (``colcon build``: found
through the ament index; ``pip install .``: ``<prefix>/share/stl_pi2_ros``, where setup.py's
``data_files`` go).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ConfigError

PACKAGE = "stl_pi2_ros"

#: A file every ``config/`` of this package holds (tells a share directory from another).
_MARKER = "consensus.yaml"


def _candidates() -> list[Path]:
    """Return the ``config/`` directories to look in, most specific first."""
    out = [Path(__file__).resolve().parents[2] / "config"]
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            out.append(Path(get_package_share_directory(PACKAGE, print_warning=False)) / "config")
        except PackageNotFoundError:
            pass
    except ImportError:                          # no ROS: pip installs only
        pass
    out.append(Path(sys.prefix) / "share" / PACKAGE / "config")
    return out


def config_dir() -> Path:
    """Return the package's ``config/`` (module docstring); the source tree's if none has it."""
    candidates = _candidates()
    for c in candidates:
        if (c / _MARKER).is_file():
            return c
    return candidates[0]


def default_scenario() -> str:
    """``config/consensus.yaml``."""
    return str(config_dir() / _MARKER)


def _resolve(value, what: str, params: bool) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"expected the path of a {what}")
    p = Path(value).expanduser()
    if p.is_file():
        return p
    cfg = config_dir()
    if not p.is_absolute():
        for cand in (cfg / value, cfg / f"{value}.yaml"):
            if cand.is_file():
                return cand
    names = sorted(f.name for f in cfg.glob("*.yaml") if f.name.endswith("_params.yaml") == params)
    kind = "params file" if params else "scenario"
    raise ConfigError(f"no such {what} (nor a {kind} in {cfg}: {names})")


def resolve_scenario(value: str) -> Path:
    """Resolve a scenario argument: a path, or a name in ``config/`` (``.yaml`` optional).

    Raises
    ------
    ConfigError
        Naming the scenarios that exist.
    """
    return _resolve(value, "scenario file", params=False)


def resolve_params(value: str) -> Path:
    """Resolve a params file argument: a path, or a name in ``config/`` (``.yaml`` optional).

    Raises
    ------
    ConfigError
        Naming the params files that exist.
    """
    return _resolve(value, "params file", params=True)


__all__ = ["PACKAGE", "config_dir", "default_scenario", "resolve_scenario", "resolve_params"]
