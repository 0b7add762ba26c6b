"""The handoff protocol's bookkeeping (no rclpy), shared by cell_controller and fine_motion.

Exactly one controller commands each plant state. Control passes with a handoff naming the new
owner and the stamp of the last state the old owner commanded; the new owner commands every
state newer than that — including one it has already received, at once — and answers a resend
of a state it owns (the plant sends a state again when no command came).
"""

from __future__ import annotations

import collections
import enum


#: Readable states in a row older than the newest after which the stream's clock is taken to
#: have gone back (a restarted plant, or one state stamped far ahead) and is followed from there.
#: Only readable states count: stray bad old ones (the PUMA soak's fuzz, ten in a row) restarted
#: it, and every zero effort that answered a stale state was an extra lockstep plant step.
CLOCK_RESTART_STATES = 10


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
        self.older_in_a_row = 0       # readable states older than the newest, in a row
        #: At the arrival that restarted the clock: the newest stamp before it (else None).
        self.restarted_from_ns = None

    def arrive(self, stamp_ns: int, payload, readable: bool = True) -> Arrival:
        """Classify an incoming state and remember it if newer. The
        :data:`CLOCK_RESTART_STATES`-th ``readable`` state in a row older than the newest
        restarts the clock (:meth:`restart_clock`) and is NEW; ``restarted_from_ns`` then
        holds the newest stamp before it, for the caller to report."""
        self.restarted_from_ns = None
        if stamp_ns < self.last_stamp_ns:
            self.older_in_a_row += bool(readable)
            if self.older_in_a_row < CLOCK_RESTART_STATES:
                return Arrival.OUT_OF_ORDER
            self.restarted_from_ns = self.last_stamp_ns
            self.restart_clock()
        self.older_in_a_row = 0
        if stamp_ns > self.last_stamp_ns:
            self.last_stamp_ns = stamp_ns
            self.latest = (stamp_ns, payload)
            return Arrival.NEW
        return Arrival.RESEND

    def restart_clock(self) -> None:
        """The state stream's clock went back (a restarted plant): forget every stamp; an
        owner stays owner, for every state from now on."""
        self.after_ns = self.last_stamp_ns = self.last_commanded_ns = -1
        self.latest = None
        self.older_in_a_row = 0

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


class AnswerWatch:
    """Is anyone commanding the plant? Fine motion, while it is not in charge, watches the
    state stream and the effort commands that answer it: a state left unanswered by every
    command seen, for longer than ``timeout_s`` of wall time, means the owner is gone
    (killed, or hung) and nobody would command the arm until a successor is up, or, for a
    target from a volatile publisher that is not sent again, ever.

    The wait is the oldest unanswered state's, from when it was first seen. A live owner's
    answers may always trail the newest state (in real time, under load, the next state
    arrives before the answer to the last): each state is still answered within a period or
    two, so that is not silence.

    Armed by the first command seen: a plant nobody has commanded yet has no owner to miss
    (fine motion started with ``hold_on_start`` false). Stamps are the plant's (ns); times
    are wall seconds (any monotonic clock). ``timeout_s`` 0 never reports silence."""

    #: Unanswered states remembered one by one; beyond this many, newer ones share the last
    #: entry's first-seen time (a wait reported early, never late). 256 is 2.56 s at 100 Hz.
    MAX_PENDING = 256

    def __init__(self, timeout_s: float):
        self.timeout_s = float(timeout_s)
        self.armed = False
        self.newest_state_ns = -1
        self.newest_answer_ns = -1
        #: (stamp_ns, first seen s) of each state newer than every answer, oldest first.
        self._pending = collections.deque()

    def state(self, stamp_ns: int, now_s: float) -> None:
        """A readable state arrived (a resend of the newest too: the plant still waits)."""
        if stamp_ns <= self.newest_state_ns:
            return                                    # a resend or an older one: no news
        self.newest_state_ns = stamp_ns
        if stamp_ns <= self.newest_answer_ns:
            return                                    # already answered (it overtook)
        if len(self._pending) < self.MAX_PENDING:
            self._pending.append((stamp_ns, now_s))
        else:
            self._pending[-1] = (stamp_ns, self._pending[-1][1])

    def command(self, answers_ns: int | None) -> None:
        """An effort command arrived answering the state stamped ``answers_ns`` (None: it
        does not say, as another package's controller: taken as answering the newest)."""
        self.armed = True
        answered = self.newest_state_ns if answers_ns is None else int(answers_ns)
        self.newest_answer_ns = max(self.newest_answer_ns, answered)
        while self._pending and self._pending[0][0] <= self.newest_answer_ns:
            self._pending.popleft()

    def silent_for_s(self, now_s: float) -> float | None:
        """How long the oldest unanswered state has waited, once that is past
        ``timeout_s`` (else None)."""
        if not self.armed or self.timeout_s <= 0.0 or not self._pending:
            return None
        waited_s = now_s - self._pending[0][1]
        return waited_s if waited_s > self.timeout_s else None

    def restart(self, now_s: float | None = None) -> None:
        """Start the count again: the state clock went back (every stamp forgotten), or
        control just changed hands (``now_s``: the states still unanswered count as unanswered
        from then on)."""
        if now_s is None:
            self.newest_state_ns = self.newest_answer_ns = -1
            self._pending.clear()
        else:
            self._pending = collections.deque((stamp_ns, now_s) for stamp_ns, _ in self._pending)
