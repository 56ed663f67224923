"""The one error the bag layer raises, so callers catch a single type with a one-line reason."""

from __future__ import annotations

__all__ = ['BagError']


class BagError(Exception):
    """A bag that cannot be written, opened or turned into transitions; the message says why."""
