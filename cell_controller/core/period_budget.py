"""The controller period as a budget (no rclpy): callbacks that take longer are counted.

A node's state callback must finish within the controller period, or the next state waits and
the command is late. Each node keeps a :class:`PeriodBudget`, records every state callback's
wall time in it, logs an overrun when one happens and reports the counts in its diagnostics,
so an overrun is never silent.

:func:`freeze_heap` keeps the garbage collector out of the period: a full collection
traverses every container alive, and the PUMA's tables hold ~10⁶ list items once a target is
taken up (a full collection then takes ~55 ms, five periods). Frozen objects are never
traversed again, so the nodes freeze the heap once they are built and after each target.
"""

from __future__ import annotations

import dataclasses
import gc
import math

from cell_tables.errors import ConfigError


@dataclasses.dataclass
class PeriodBudget:
    """Callbacks against ``period_s`` (s, > 0): ``calls``, ``overruns`` (took longer than the
    period) and ``worst_s`` (the longest, s)."""

    period_s: float
    calls: int = 0
    overruns: int = 0
    worst_s: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.period_s, (int, float)) and math.isfinite(self.period_s)
                and self.period_s > 0):
            raise ConfigError(f"period_s: expected a finite number > 0 instead of "
                              f"{self.period_s!r}")

    def record(self, elapsed_s: float) -> bool:
        """Count one callback of ``elapsed_s`` (s); True if it overran the period."""
        self.calls += 1
        self.worst_s = max(self.worst_s, elapsed_s)
        if elapsed_s > self.period_s:
            self.overruns += 1
            return True
        return False

    def summary(self) -> dict:
        """The counts as diagnostics values (strings keyed by name)."""
        return {"state_callbacks": str(self.calls), "period_overruns": str(self.overruns),
                "worst_callback_ms": f"{self.worst_s * 1e3:.3f}",
                "period_ms": f"{self.period_s * 1e3:.3f}"}


def freeze_heap() -> None:
    """Move every object alive now into the collector's permanent generation (``gc.freeze``:
    O(1), nothing is collected or copied): called outside the period-critical callbacks, when
    a node is built and when a target has been taken up."""
    gc.freeze()


__all__ = ["PeriodBudget", "freeze_heap"]
