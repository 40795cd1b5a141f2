"""YAML 1.2 reading of scenario files and ``--set`` values (ruamel.yaml's safe loader).

PyYAML follows YAML 1.1, where a float needs a dot: ``2e-7`` is the *string* ``'2e-7'`` and
``yes``/``on`` are booleans. Users write ``2e-7``; YAML 1.2 (the core schema) reads it as a
float, and reads ``yes``/``on`` as strings. Every YAML this package parses goes through
``load``. (Node parameters files are parsed by ROS itself, ``rcl_yaml_param_parser``: it
types a scalar with ``strtol`` and then ``strtod``, so ``2e-7`` is a double there too.)
"""

from __future__ import annotations

from ..errors import ConfigError


def _yaml():
    from ruamel.yaml import YAML

    # typ="safe": plain Python objects only; pure: the same rules with or without the C
    # extension. Duplicate keys are errors (ruamel's default).
    return YAML(typ="safe", pure=True)


def load(text, where: str):
    """Parse YAML 1.2 text (a ``str`` or a text stream) into plain Python objects.

    Raises
    ------
    ConfigError
        If the text is not valid YAML; the message starts with ``where``.
    """
    from ruamel.yaml.error import MarkedYAMLError, YAMLError

    try:
        data = _yaml().load(text)
    except MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = " ".join(str(e.problem or e.context or "").split())
        raise ConfigError(f"{where}: not valid YAML{at}: {problem}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{where}: not a UTF-8 text file ({e.reason} at byte {e.start})") \
            from None
    except (YAMLError, ValueError, TypeError) as e:    # e.g. a date out of range
        raise ConfigError(f"{where}: not valid YAML: {' '.join(str(e).split())}") from None
    _check_acyclic(data, where)
    return data


def load_value(text: str, where: str):
    """One ``KEY=VALUE`` value (``--set``, ``--variant``): YAML 1.2, and not empty.

    The one reading of a value given on a command line, so that ``train --set`` and
    ``experiment --variant`` agree (``off`` is the string ``'off'``, ``2e-7`` a float).

    Raises
    ------
    ConfigError
        If the text is not YAML or has no value; the message starts with ``where``.
    """
    value = load(text, where) if str(text).strip() else None
    if value is None:
        raise ConfigError(f"{where}: expected a value after '='")
    return value


def _check_acyclic(data, where: str) -> None:
    """Refuse an alias that contains itself (``&a [*a]``): nothing could validate it."""
    stack = [(data, ())]
    while stack:
        node, parents = stack.pop()
        if isinstance(node, (list, dict)):
            if any(node is p for p in parents):
                raise ConfigError(f"{where}: a YAML alias refers to a node that contains it")
            children = node.values() if isinstance(node, dict) else node
            stack.extend((c, parents + (node,)) for c in children)


def load_file(path):
    """Parse a YAML 1.2 file.

    Raises ``FileNotFoundError`` if there is no such file, ``ConfigError`` for a directory, an
    unreadable file or invalid YAML.
    """
    from pathlib import Path

    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory; expected a scenario YAML file")
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file; expected a scenario YAML file")
    try:
        with path.open(encoding="utf-8") as f:
            return load(f, str(path))
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
