"""The handoff protocol's bookkeeping (no rclpy), shared by cell_controller and fine_motion.

Exactly one controller commands each plant state. Control passes with a handoff naming the new
owner and the stamp of the last state the old owner commanded; the new owner commands every
state newer than that — including one it has already received, at once — and answers a resend
of a state it owns (the plant sends a state again when no command came).
"""

from __future__ import annotations

import enum


class Arrival(enum.Enum):
    NEW = "new"              # a newer state: command it if we own it
    RESEND = "resend"        # the same stamp again: the plant is still waiting
    OUT_OF_ORDER = "out_of_order"


class OwnershipGate:
    """Tracks ownership, the handoff stamp and the newest state of one controller."""

    def __init__(self, owner: bool = False):
        self.owner = owner
        self.after_ns = -1            # command states newer than this
        self.last_stamp_ns = -1
        self.last_commanded_ns = -1
        self.latest = None            # (stamp_ns, payload) of the newest state

    def arrive(self, stamp_ns: int, payload) -> Arrival:
        """Classify an incoming state and remember it if newer."""
        if stamp_ns > self.last_stamp_ns:
            self.last_stamp_ns = stamp_ns
            self.latest = (stamp_ns, payload)
            return Arrival.NEW
        return Arrival.RESEND if stamp_ns == self.last_stamp_ns else Arrival.OUT_OF_ORDER

    def restart_clock(self) -> None:
        """The state stream's clock went back (a restarted plant): forget every stamp; an
        owner stays owner, for every state from now on."""
        self.after_ns = self.last_stamp_ns = self.last_commanded_ns = -1
        self.latest = None

    def owns(self, stamp_ns: int) -> bool:
        return self.owner and stamp_ns > self.after_ns

    def take(self, after_ns: int):
        """Become owner for states newer than ``after_ns``; return a stored state to command
        at once (``(stamp_ns, payload)``: newer than ``after_ns`` and not commanded here yet)
        or None."""
        self.owner, self.after_ns = True, after_ns
        # Never a state this side has commanded already (a handoff that only confirms
        # ownership must not command a state twice: in lockstep that is an extra step).
        if self.latest is not None and self.latest[0] > max(after_ns, self.last_commanded_ns):
            return self.latest
        return None

    def give_up(self) -> int:
        """Stop commanding; returns the stamp to put in the handoff (−1: none commanded)."""
        self.owner = False
        return self.last_commanded_ns

    def commanded(self, stamp_ns: int) -> None:
        self.last_commanded_ns = max(self.last_commanded_ns, stamp_ns)
