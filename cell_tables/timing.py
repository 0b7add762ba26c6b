"""Timing contracts: every pair of periods that must divide evenly is checked here, once."""

from .errors import TimingError

#: Relative tolerance on the ratio of two periods (float seconds read from YAML).
_RATIO_TOL = 1e-9


def compute_n_steps(long_period_s: float, short_period_s: float, *, what: str = "") -> int:
    """Return ``long_period_s / short_period_s`` as an integer ≥ 1.

    Like dm_control's ``compute_n_steps``: the longer period must be a whole multiple of the
    shorter one, otherwise :class:`TimingError` names both numbers.

    Parameters
    ----------
    long_period_s, short_period_s : float
        Periods in seconds, both finite and > 0.
    what : str
        Names the two periods in the error message, e.g. ``"dt_cell_s / integration_step_s"``.
    """
    label = f" ({what})" if what else ""
    for value in (long_period_s, short_period_s):
        if not (value > 0.0 and value < float("inf")):
            raise TimingError(f"periods must be finite and > 0{label}: got {long_period_s!r} "
                              f"and {short_period_s!r}")
    ratio = long_period_s / short_period_s
    n_steps = round(ratio)
    if n_steps < 1 or abs(ratio - n_steps) > _RATIO_TOL * max(1.0, ratio):
        raise TimingError(
            f"{long_period_s!r} s is not a whole multiple of {short_period_s!r} s{label}: "
            f"ratio {ratio!r}")
    return int(n_steps)
