"""Exceptions with messages that name the problem (never a raw traceback for bad input)."""


class CutCellPicError(Exception):
    """Base class of the errors this package raises for bad input or failed runs."""


class GeometryError(CutCellPicError, ValueError):
    """A geometry file or surface that cannot be used: open, empty, unknown format, wrong units."""


class GridError(CutCellPicError, ValueError):
    """A grid that cannot hold the case, or a geometry that misses it."""
