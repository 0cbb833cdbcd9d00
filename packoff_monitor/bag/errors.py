"""Errors of the bag layer."""

from packoff_monitor.errors import BagError

__all__ = ['BagError', 'IndexUnusable']


class IndexUnusable(Exception):
    """An MCAP file cannot be read through its index (the reader then iterates with rosbags)."""
