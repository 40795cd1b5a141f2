"""Exception types of the package.

Input is validated at the boundary (scenario files, public functions); the inner loops trust
their arguments. Both types subclass builtins so that callers may catch ``ValueError``.
"""


class ConfigError(ValueError):
    """A scenario or parameter value is invalid.

    The message names the key, the offending value and what was expected.
    """


class ShapeError(ValueError):
    """An array argument has the wrong shape."""
