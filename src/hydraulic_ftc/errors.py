"""Exceptions raised by hydraulic_ftc.

Every validation error names the offending field so a user can fix the input.
"""


class HftcError(Exception):
    """Base class for all hydraulic_ftc errors."""


class ConfigError(HftcError):
    """A configuration file or value is malformed or out of range."""


class TrajectoryError(HftcError):
    """A reference trajectory is malformed (NaN, non-increasing time, outside the stroke)."""


class SimulationError(HftcError):
    """A simulation could not be run or produced non-finite values."""


class ControllerInputError(HftcError, TypeError):
    """An array of the wrong dtype, shape or memory layout given to the compiled controller."""


class HftcWarning(UserWarning):
    """Something the user should know that does not stop the command (the CLI prints it as
    one line on stderr): a likely unit mix-up, a recording read only in part."""
