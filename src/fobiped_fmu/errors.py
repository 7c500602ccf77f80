"""Error types of fobiped_fmu: one per failure family, each raised with the offending name and value."""


class FobipedError(Exception):
    """Base of every error raised by fobiped_fmu."""


class ParameterError(FobipedError, ValueError):
    """A parameter is out of range, of the wrong type or of the wrong dimension.

    The message names the parameter and the bad value, e.g. ``alpha = 1.5 is outside (0, 1)``.
    """


class InputError(FobipedError, ValueError):
    """A signal fed to a block at run time is non-finite or has the wrong shape."""


class StateError(FobipedError, ValueError):
    """A saved state given to ``set_state`` does not fit the block."""


class ScenarioError(FobipedError, ValueError):
    """A scenario file or dict is malformed: unknown key, wrong type, value out of range."""


class SystemError_(FobipedError, ValueError):
    """A co-simulation system (components + connections) is inconsistent."""
