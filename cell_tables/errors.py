"""Exception hierarchy of the offline core.

Misuse (wrong shapes, mismatched tables, bad configuration) raises one of these; expected
outcomes (a target that cannot be reached, a state outside the swath) are values, never
exceptions (see :class:`cell_tables.pipeline.schedules.PlanStatus`).
"""


class CellMappingError(Exception):
    """Base class of every error raised by this package."""


class DimensionError(CellMappingError, ValueError):
    """An array or list has the wrong shape or length ("expected 2 instead of 3")."""


class TimingError(CellMappingError, ValueError):
    """Two timing parameters do not divide evenly; the message gives both numbers."""


class ConfigError(CellMappingError, ValueError):
    """A configuration file has an unknown key, a missing key or a bad value."""


class TableFileError(CellMappingError, OSError):
    """A table file is missing, truncated, corrupted, of another version or mismatched."""


class ClosedFormError(CellMappingError, RuntimeError):
    """A closed form of a model's dynamics cannot be generated, or disagrees with the Pinocchio
    model it was generated from."""


def readonly(array, dtype):
    """A read-only copy of ``array`` as ``dtype`` (arrays held by frozen dataclasses)."""
    import numpy as np
    array = np.array(array, dtype=dtype, copy=True)
    array.flags.writeable = False
    return array


def expect_shape(name, array, shape):
    """Raise :class:`DimensionError` unless ``array.shape`` matches ``shape``.

    ``None`` in ``shape`` matches any length on that axis.
    """
    actual = tuple(array.shape)
    if len(actual) != len(shape) or any(
        want is not None and want != got for want, got in zip(shape, actual)
    ):
        raise DimensionError(f"{name}: expected shape {shape} instead of {actual}")
