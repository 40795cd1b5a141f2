"""Exception types of the package.

Input is validated at the boundary (scenario files, public functions); the inner loops trust
their arguments. All types subclass ``ValueError`` so that callers may catch that.
"""


class ConfigError(ValueError):
    """A scenario or parameter value is invalid.

    The message names the key, the offending value and what was expected.
    """


class ShapeError(ValueError):
    """An array argument has the wrong shape."""


class RecordingError(ValueError):
    """An episode file cannot be read as one, or an ``EpisodeWriter`` is used out of order.

    Not MCAP, not an episode, or damaged.
    """
