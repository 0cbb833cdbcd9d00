"""Errors raised by packoff_monitor, each carrying one line for a person.

Every error names the file, key or topic it is about, so that the command
line tools can print ``str(err)`` and exit non-zero without a traceback.
"""


class PackoffError(Exception):
    """Base class: a one-line, human-readable problem with an input."""


class WellFileError(PackoffError):
    """A well file is missing, unreadable, or has a missing/nonsensical key."""


class CalibrationError(PackoffError):
    """A calibration file is missing or inconsistent, or a fit failed."""


class ScenarioError(PackoffError):
    """A scenario file is missing or has a missing/nonsensical key."""


class BagError(PackoffError):
    """A bag is missing, unreadable, truncated, or lacks a required topic."""


class DataError(PackoffError):
    """Input values are unusable (NaN, out of range, wrong shape)."""
