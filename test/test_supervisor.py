"""The ROS-free cores of the gross controller: supervisor, handoff gate, joint I/O.

No rclpy here: the supervisor is driven with plain values, in a closed loop with the model
and a stand-in for fine motion that answers release requests as the protocol says.
"""

import math

import numpy as np
import pytest
from conftest import LATTICE_DT_S, LATTICE_H_X, compile_small_puma_swath, make_lattice_tables
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st

from cell_controller.core.handoff import Arrival, OwnershipGate
from cell_controller.core.joint_io import StateError, state_from_named
from cell_controller.core.limits import StateLimits
from cell_controller.core.supervisor import (TERMINAL_PHASES, Command, Handoff, ReleaseRequest,
                                             Status, StatusEvent, StatusPhase, Supervisor)
from cell_tables.errors import ConfigError
from cell_tables.models import simulate
from cell_tables.pipeline.tablefile import open_tables as load_tables

PERIOD_NS = int(LATTICE_DT_S * 1e9)


@pytest.fixture(scope="module")
def lattice(lattice_tables):
    return load_tables(lattice_tables)


class Loop:
    """The supervisor, the model as plant, and fine motion reduced to the protocol: it yields
    at the first state from a release request's activation stamp, and holds what it is
    handed (an ideal hold: the state stays where it is)."""

    def __init__(self, tables, policy="nominal", x0=-12 * LATTICE_H_X, **kwargs):
        self.tables = tables
        self.sup = Supervisor.from_tables(tables, policy, **kwargs)
        self.state = (float(x0), 0.0)
        self.stamp_ns = 0
        self.now_s = 0.0
        self.out = list(self.sup.started())
        self.yield_at = None

    def statuses(self, target_id=None):
        return [a.payload for a in self.out if type(a) is Status
                and (target_id is None or a.payload["target_id"] == target_id)]

    def events(self, target_id=None):
        return [s["event"] for s in self.statuses(target_id)]

    def of(self, kind):
        return [a for a in self.out if type(a) is kind]

    def feed(self, actions):
        self.out.extend(actions)
        return actions

    def target(self, x, target_id, activation_ns=0, error=None):
        return self.feed(self.sup.on_target(activation_ns, (x, 0.0), target_id, self.now_s,
                                            error))

    def step(self, state=None, error=None):
        """One plant period: integrate under the last command, then a new state."""
        commands = [a for a in self.out if type(a) is Command]
        effort = commands[-1].effort if commands and self.sup.gate.owner else (0.0,)
        if state is None:
            if self.sup.gate.owner:
                self.state = tuple(simulate(self.tables.model, np.array(self.state),
                                            np.array(effort), LATTICE_DT_S, 0.01).tolist())
            state = self.state
        self.stamp_ns += PERIOD_NS
        self.now_s += LATTICE_DT_S
        releases = [a for a in self.out if type(a) is ReleaseRequest]
        if releases and not self.sup.gate.owner and self.sup.awaiting_release:
            if releases[-1].activation_ns <= self.stamp_ns:
                self.feed(self.sup.on_handoff(self.stamp_ns - PERIOD_NS, self.now_s))
        return self.feed(self.sup.on_state(self.stamp_ns, state, self.now_s, error))

    def run_until(self, predicate, max_steps=200):
        for _ in range(max_steps):
            if predicate():
                return True
            self.step()
        return predicate()


def _assert_invariants(loop):
    limits = loop.sup.limits
    allowed = {tuple(e) for e in loop.tables.model.bang_bang_inputs().tolist()} | {loop.sup.zero}
    for action in loop.out:
        if type(action) is Command:
            assert all(math.isfinite(x) for x in action.effort)
            assert tuple(action.effort) in allowed
        elif type(action) is Handoff:
            assert all(math.isfinite(x) for x in action.target)
            for j in range(limits.n_joints):
                assert limits.position_lo[j] <= action.target[j] <= limits.position_hi[j]
        elif type(action) is Status:
            assert StatusEvent(action.payload["event"])          # a member of the closed set
            assert StatusPhase(action.payload["phase"])


# ----------------------------------------------------------------------------- closed loop
def test_closed_loop_plans_follows_arrives_and_hands_over(lattice):
    loop = Loop(lattice)
    loop.target(12 * LATTICE_H_X, "a")
    assert loop.of(ReleaseRequest) == [ReleaseRequest(0)]
    assert loop.run_until(lambda: "arrived" in loop.events("a"))
    events = loop.events("a")
    assert events[0] == "target_received" and events[1] == "planned"
    assert set(events[2:-1]) == {"on_plan"} and events[-1] == "arrived"
    handoff = loop.of(Handoff)[-1]
    assert handoff.target == (12 * LATTICE_H_X, 0.0)
    assert not loop.sup.gate.owner
    assert loop.statuses("a")[-1]["phase"] == "arrived"
    _assert_invariants(loop)


def test_every_status_names_its_own_targets_phase(lattice):
    """Issue 10, 4: a received target carried the previous status's phase (rejected)."""
    loop = Loop(lattice)
    loop.target(3.0, "bad")
    loop.target(12 * LATTICE_H_X, "good")
    received = [s for s in loop.statuses("good") if s["event"] == "target_received"]
    assert [s["phase"] for s in received] == ["pending"]
    assert loop.statuses("bad")[-1]["phase"] == "rejected"
    assert loop.run_until(lambda: "arrived" in loop.events("good"))
    assert "rejected" not in {s["phase"] for s in loop.statuses("good")}


def test_a_newer_target_supersedes_a_future_one_and_the_release_is_resent(lattice):
    """Issue 10, 5: after a target stamped 2³¹−1 s, a stamp-0 target never ran."""
    loop = Loop(lattice, release_retry_s=0.3)
    far = (2 ** 31 - 1) * 1_000_000_000
    loop.target(0.1, "far", activation_ns=far)
    loop.step()
    loop.target(12 * LATTICE_H_X, "now")
    assert [r.activation_ns for r in loop.of(ReleaseRequest)] == [far, 0]
    assert loop.statuses("far")[-1]["event"] == "superseded"
    assert loop.statuses("far")[-1]["phase"] == "superseded"
    # Unanswered (fine motion did not hear it): asked again after release_retry_s.
    loop.sup.awaiting_release = True
    n = len(loop.of(ReleaseRequest))
    loop.feed(loop.sup.tick(loop.now_s + 0.31))
    assert len(loop.of(ReleaseRequest)) == n + 1 and loop.of(ReleaseRequest)[-1] == \
        ReleaseRequest(0)
    assert loop.run_until(lambda: "arrived" in loop.events("now"))


def test_pending_target_while_moving_preempts_at_its_stamp(lattice):
    loop = Loop(lattice, x0=-20 * LATTICE_H_X)
    loop.target(20 * LATTICE_H_X, "first")
    assert loop.run_until(lambda: len(loop.events("first")) >= 4)
    activation = loop.stamp_ns + 3 * PERIOD_NS
    loop.target(0.0, "second", activation_ns=activation)
    assert loop.run_until(lambda: "preempted" in loop.events("first"))
    preempted = loop.statuses("first")[-1]
    assert preempted["phase"] == "preempted" and preempted["stamp_ns"] == activation
    assert loop.run_until(lambda: "arrived" in loop.events("second"))
    assert [s["phase"] for s in loop.statuses("first")][-1] in {p.value for p in
                                                                 TERMINAL_PHASES}


def test_implausible_state_gets_zero_effort_and_is_never_held(lattice):
    """Issue 10, 2: q = 1e20 was handed to fine motion as the position to hold."""
    loop = Loop(lattice)
    loop.target(12 * LATTICE_H_X, "t")
    assert loop.run_until(lambda: len(loop.events("t")) >= 3)
    handoffs = len(loop.of(Handoff))
    actions = loop.step(state=(1e20, 0.0))
    assert [a.effort for a in actions if type(a) is Command] == [(0.0,)]
    bad = [a.payload for a in actions if type(a) is Status][-1]
    assert bad["event"] == "bad_state" and "implausible" in bad["message"]
    assert len(loop.of(Handoff)) == handoffs
    assert loop.run_until(lambda: "arrived" in loop.events("t"))    # and it carries on
    _assert_invariants(loop)


def test_outside_the_swath_fine_motion_holds_back_inside(lattice):
    """Issue 10, 7: the arm was held outside the swath, and every target then refused."""
    loop = Loop(lattice)
    limits = loop.sup.limits
    loop.target(12 * LATTICE_H_X, "t")
    assert loop.run_until(lambda: len(loop.events("t")) >= 3)
    outside = limits.position_hi[0] + 0.1                 # plausible, but in no cell
    assert limits.implausible((outside, 0.0)) is None
    actions = loop.step(state=(outside, 0.0))
    lost = [a.payload for a in actions if type(a) is Status][-1]
    assert lost["event"] == "lost" and lost["phase"] == "outside_swath"
    handoff = [a for a in actions if type(a) is Handoff][-1]
    assert handoff.target == (limits.hold_hi[0], 0.0) == tuple(lost["hold"])
    assert limits.hold_hi[0] < limits.position_hi[0]          # strictly inside: in a cell
    # Fine motion holds there, which is in the swath: a normal target is accepted and reached.
    loop.state = handoff.target
    loop.target(0.0, "back")
    assert loop.run_until(lambda: "arrived" in loop.events("back"))
    _assert_invariants(loop)


def test_unreachable_target_holds_where_it_is(tmp_path):
    target = (12 * LATTICE_H_X, 0.0)
    tables = load_tables(make_lattice_tables(tmp_path / "walled.npz",
                                             unreachable_target=target))
    loop = Loop(tables)
    loop.target(target[0], "walled")
    assert loop.run_until(lambda: "lost" in loop.events("walled"))
    assert loop.statuses("walled")[-1]["phase"] == "unreachable"
    assert loop.of(Handoff)[-1].target[0] == pytest.approx(-12 * LATTICE_H_X, abs=0.02)


def test_bad_states_when_not_in_charge_are_reported_once_per_kind(lattice):
    """Issue 10, 6: tables for other joints started silently (fine motion was in charge)."""
    loop = Loop(lattice)
    for _ in range(3):
        loop.step(error="unknown joint name(s) ['pendulum_joint']; expected ['slider']")
    bad = [s for s in loop.statuses() if s["event"] == "bad_state"]
    assert len(bad) == 1 and bad[0]["level"] == "error" and "expected ['slider']" in \
        bad[0]["message"]
    assert not loop.of(Command)


def test_state_watchdog_zeroes_effort_then_replans(lattice):
    loop = Loop(lattice, state_timeout_s=0.25)
    loop.target(12 * LATTICE_H_X, "t")
    assert loop.run_until(lambda: len(loop.events("t")) >= 3)
    loop.feed(loop.sup.tick(loop.now_s + 0.2))
    assert "state_lost" not in loop.events()
    loop.feed(loop.sup.tick(loop.now_s + 0.3))
    assert loop.events()[-1] == "state_lost" and loop.of(Command)[-1].effort == (0.0,)
    loop.step()
    assert loop.events()[-2:] == ["state_restored", "replanned"]


def test_fault_and_shutdown_leave_fine_motion_holding_inside_the_swath(lattice):
    for stop in ("fault", "shutdown"):
        loop = Loop(lattice)
        loop.target(12 * LATTICE_H_X, "t")
        assert loop.run_until(lambda: len(loop.events("t")) >= 3)
        loop.target(0.0, "next", activation_ns=10 ** 12)
        actions = loop.feed(loop.sup.fault("DimensionError: boom", loop.now_s)
                            if stop == "fault" else loop.sup.shutdown())
        handoff = [a for a in actions if type(a) is Handoff]
        assert len(handoff) == 1 and handoff[0].target[0] == pytest.approx(loop.state[0])
        assert loop.statuses("t")[-1]["phase"] == "stopped"
        assert loop.statuses("next")[-1]["phase"] == "stopped"      # nothing left pending
        assert loop.statuses("t")[-1]["event"] == stop
        assert not loop.sup.gate.owner and loop.sup.pending is None


def test_every_event_of_the_closed_set_is_emitted(lattice, tmp_path):
    seen = set()
    loop = Loop(lattice, state_timeout_s=0.25)
    loop.target(3.0, "rejected")
    loop.target(0.1, "superseded", activation_ns=10 ** 15)
    loop.target(12 * LATTICE_H_X, "a")
    assert loop.run_until(lambda: len(loop.events("a")) >= 4)
    loop.step(state=(loop.state[0], loop.state[1] + 0.35))           # off the plan: replans
    loop.target(-12 * LATTICE_H_X, "b")                              # pre-empts a
    loop.step()
    loop.step(error="non-finite value in state [nan, 0.0]")
    loop.feed(loop.sup.on_state(loop.stamp_ns - 2 * PERIOD_NS, loop.state, loop.now_s))
    loop.feed(loop.sup.tick(loop.now_s + 1.0))
    loop.step()
    loop.feed(loop.sup.on_state(10 ** 18, loop.state, loop.now_s))   # one stamped far ahead
    for _ in range(10):
        loop.step(state=loop.state)                # dropped as older (the plant waits)
    assert "clock_restarted" in loop.events()
    assert loop.run_until(lambda: "arrived" in loop.events("b"))
    loop.target(0.0, "c")
    loop.step(state=(0.3, 0.0))                                      # outside the swath: lost
    loop.target(0.0, "d")                     # the arm still outside: the target waits
    loop.feed(loop.sup.fault("boom", loop.now_s))
    loop.feed(loop.sup.shutdown())
    seen = set(loop.events())
    assert seen == {e.value for e in StatusEvent}, {e.value for e in StatusEvent} - seen
    _assert_invariants(loop)


def test_a_restarted_state_clock_is_followed_after_ten_older_states(lattice):
    """A restarted plant starts its clock again at 0: without this every later state was
    dropped as out of order, for good."""
    from cell_controller.core.supervisor import CLOCK_RESTART_STATES
    loop = Loop(lattice)
    loop.stamp_ns = 100 * 1_000_000_000                         # the plant has run 100 s
    loop.target(12 * LATTICE_H_X, "t")
    assert loop.run_until(lambda: len(loop.events("t")) >= 4)
    loop.stamp_ns = 0                                           # the plant restarted
    for _ in range(CLOCK_RESTART_STATES - 1):
        loop.step(state=loop.state)                             # dropped: the plant waits
    assert loop.events()[-1] == "out_of_order"
    commands = len(loop.of(Command))
    loop.step(state=loop.state)
    assert "clock_restarted" in loop.events()[-3:]
    assert len(loop.of(Command)) == commands + 1 and loop.sup.gate.owner
    assert loop.run_until(lambda: "arrived" in loop.events("t"))


def test_bad_old_states_never_restart_the_clock(lattice):
    """Seen in the PUMA soak: stray bad states stamped in the past (fuzz), ten and more in a
    row, restarted the clock; then each was answered, an extra plant step in lockstep. Bad
    old states are dropped and do not count (nor reset the count of readable ones)."""
    from cell_controller.core.supervisor import CLOCK_RESTART_STATES
    loop = Loop(lattice)
    loop.stamp_ns = 100 * 1_000_000_000
    loop.target(12 * LATTICE_H_X, "t")
    assert loop.run_until(lambda: len(loop.events("t")) >= 4)
    newest, commands = loop.sup.gate.last_stamp_ns, len(loop.of(Command))
    for k in range(3 * CLOCK_RESTART_STATES):
        loop.feed(loop.sup.on_state(newest - (k + 1) * 1_000_000, loop.state, loop.now_s,
                                    error="non-finite value in state [nan, 0.0]"))
        loop.feed(loop.sup.on_state(newest - (k + 1) * 1_000_000,
                                    (1e308, loop.state[1]), loop.now_s))      # implausible
    assert "clock_restarted" not in loop.events()
    assert len(loop.of(Command)) == commands and loop.sup.gate.last_stamp_ns == newest
    # Readable old states still restart it, bad ones between them notwithstanding.
    loop.stamp_ns = 0
    for _ in range(CLOCK_RESTART_STATES - 1):
        loop.step(state=loop.state)
        loop.feed(loop.sup.on_state(1, loop.state, loop.now_s, error="expected 1 position"))
    assert "clock_restarted" not in loop.events()
    loop.step(state=loop.state)
    assert "clock_restarted" in loop.events()[-3:]


def test_policy_changes_only_between_targets(lattice):
    loop = Loop(lattice)
    loop.sup.set_policy("generalized")
    assert loop.sup.policy == "generalized"
    loop.target(12 * LATTICE_H_X, "t")
    with pytest.raises(ConfigError, match="between targets"):
        loop.sup.set_policy("nominal")
    with pytest.raises(ConfigError):
        Supervisor.from_tables(lattice, "fastest")


# ----------------------------------------------------------------------------- fuzz (no ROS)
_finite = st.floats(-0.5, 0.5)
_any = st.one_of(_finite, st.floats(allow_nan=True, allow_infinity=True),
                 st.sampled_from([1e20, -1e20, 1e308, math.nan, math.inf, -math.inf]))
_input = st.one_of(
    st.tuples(st.just("state"), st.integers(-3, 5), _any, _any),
    st.tuples(st.just("target"), st.sampled_from([0, 10 ** 9, (2 ** 31 - 1) * 10 ** 9]),
              _any, _any),
    st.tuples(st.just("handoff"), st.integers(-2, 5), st.just(0.0), st.just(0.0)),
    st.tuples(st.just("tick"), st.floats(0.0, 2.0), st.just(0.0), st.just(0.0)),
)


@seed(20261214)
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_input, min_size=1, max_size=60))
def test_fuzzed_inputs_keep_the_safety_invariants(lattice, inputs):
    loop = Loop(lattice)
    for kind, a, x, v in inputs:
        if kind == "state":
            loop.stamp_ns += a * PERIOD_NS
            loop.feed(loop.sup.on_state(loop.stamp_ns, (x, v), loop.now_s))
        elif kind == "target":
            loop.feed(loop.sup.on_target(a, (x, v), f"t{len(loop.out)}", loop.now_s))
        elif kind == "handoff":
            loop.feed(loop.sup.on_handoff(loop.stamp_ns + a * PERIOD_NS, loop.now_s))
        else:
            loop.now_s += a
            loop.feed(loop.sup.tick(loop.now_s))
    _assert_invariants(loop)
    # Every target ends, or is the one in effect or pending: nothing is left without a word.
    for target_id in {s["target_id"] for s in loop.statuses() if s["target_id"]}:
        last = loop.statuses(target_id)[-1]
        assert (StatusPhase(last["phase"]) in TERMINAL_PHASES
                or target_id in (loop.sup.target_id, getattr(loop.sup.pending, "target_id",
                                                             None)))


# ----------------------------------------------------------------------------- gate, joint I/O
def test_ownership_gate_classifies_and_hands_over():
    gate = OwnershipGate(owner=False)
    assert gate.arrive(10, "a") is Arrival.NEW and not gate.owns(10)
    assert gate.arrive(10, "a") is Arrival.RESEND
    assert gate.arrive(5, "b") is Arrival.OUT_OF_ORDER and gate.latest == (10, "a")
    assert gate.take(5) == (10, "a")            # a newer state already here: command it now
    assert gate.owns(10) and not gate.owns(5)
    gate.commanded(10)
    assert gate.give_up() == 10 and not gate.owner
    assert gate.take(10) is None
    gate.arrive(20, "c")
    gate.commanded(20)
    assert gate.take(5) is None                 # 20 was commanded here: never twice


@pytest.mark.parametrize("interleaved", ["none", "unreadable", "resend"])
def test_ownership_gate_restarts_its_clock_after_ten_readable_older_states(interleaved):
    """The one place of the rule both controllers follow: the 10th readable state in a row
    older than the newest is NEW, after a clock restart that keeps the owner; unreadable old
    states do not count, and a newer or resent state starts the count again."""
    from cell_controller.core.handoff import CLOCK_RESTART_STATES

    gate = OwnershipGate(owner=False)
    gate.take(-1)
    assert gate.arrive(5_000, "x") is Arrival.NEW
    gate.commanded(5_000)
    for k in range(CLOCK_RESTART_STATES - 1):
        assert gate.arrive(k, "old") is Arrival.OUT_OF_ORDER and gate.restarted_from_ns is None
        if interleaved == "unreadable":
            assert gate.arrive(1, None, readable=False) is Arrival.OUT_OF_ORDER
    if interleaved == "resend":
        assert gate.arrive(5_000, "x") is Arrival.RESEND       # the count starts again
        for k in range(CLOCK_RESTART_STATES - 1):
            assert gate.arrive(k, "old") is Arrival.OUT_OF_ORDER
    assert gate.arrive(100, "new clock") is Arrival.NEW
    assert gate.restarted_from_ns == 5_000 and gate.latest == (100, "new clock")
    assert gate.owns(100) and gate.last_commanded_ns == -1
    assert gate.arrive(110, "next") is Arrival.NEW and gate.restarted_from_ns is None
    assert gate.arrive(50, "stray") is Arrival.OUT_OF_ORDER


def test_answer_watch_reports_states_left_unanswered_past_its_time_out():
    """Fine motion's takeover rule: silence is the newest state waiting for an answer longer
    than the time-out, counted from when that state first came unanswered; only once some
    command was seen; never with a time-out of 0; a restart of the count starts it afresh."""
    from cell_controller.core.handoff import AnswerWatch

    watch = AnswerWatch(0.5)
    watch.state(10, now_s=0.0)
    assert watch.silent_for_s(9.0) is None                 # nobody has commanded yet
    watch.command(10)
    watch.state(20, now_s=1.0)
    watch.state(20, now_s=1.4)                             # a resend: still from 1.0
    assert watch.silent_for_s(1.5) is None and watch.silent_for_s(1.6) == pytest.approx(0.6)
    watch.command(10)                                      # an old answer: still waiting
    assert watch.silent_for_s(1.6) == pytest.approx(0.6)
    watch.command(None)                                    # unstamped: answers the newest
    assert watch.silent_for_s(5.0) is None
    watch.state(30, now_s=5.0)
    watch.restart(now_s=5.3)                               # control changed hands at 5.3
    assert watch.silent_for_s(5.7) is None and watch.silent_for_s(5.9) == pytest.approx(0.6)
    watch.restart()                                        # the state clock went back
    assert watch.silent_for_s(99.0) is None
    watch.state(1, now_s=6.0)
    assert watch.armed and watch.silent_for_s(6.6) == pytest.approx(0.6)
    watch.timeout_s = 0.0
    assert watch.silent_for_s(99.0) is None


@pytest.mark.parametrize("lag_periods", [1, 3, 20])
def test_answer_watch_takes_answers_that_trail_the_newest_state_for_a_live_owner(lag_periods):
    """CI, 2026-12-25: a live cell_controller's answers trailed the newest state by 3 periods
    (six nodes in one executor, real time, under load). The newest state was never answered
    when an answer came, and fine motion took the arm every second, so the move never
    arrived. The wait is the oldest unanswered state's: a lag of under the time-out is
    never silence; answers that stop are, counted from the first state left unanswered."""
    from cell_controller.core.handoff import AnswerWatch

    period_s, watch = 0.01, AnswerWatch(0.5)
    for k in range(1, 400):                                 # 4 s of states at 100 Hz
        watch.state(k, now_s=k * period_s)
        if k > lag_periods:
            watch.command(k - lag_periods)
        assert watch.silent_for_s(k * period_s + 0.005) is None
    last_answered = 399 - lag_periods
    for k in range(400, 500):                               # the owner is gone
        watch.state(k, now_s=k * period_s)
    first_unanswered_s = (last_answered + 1) * period_s
    assert watch.silent_for_s(first_unanswered_s + 0.49) is None
    assert watch.silent_for_s(first_unanswered_s + 0.6) == pytest.approx(0.6)


def test_answer_watch_past_its_memory_reports_a_wait_early_never_late():
    """Beyond MAX_PENDING unanswered states the newer ones share the last entry's time: a
    wait may be reported longer than it is (a takeover sooner), never shorter."""
    from cell_controller.core.handoff import AnswerWatch

    watch = AnswerWatch(0.5)
    watch.command(0)
    n = 4 * AnswerWatch.MAX_PENDING
    for k in range(1, n + 1):
        watch.state(k, now_s=k * 0.01)
    assert len(watch._pending) == AnswerWatch.MAX_PENDING
    watch.command(n // 2)                    # state n/2 + 1 has waited since (n/2 + 1)·10 ms
    now_s = n * 0.01 + 1.0
    true_wait_s = now_s - (n // 2 + 1) * 0.01
    assert watch.silent_for_s(now_s) >= true_wait_s
    watch.command(n)
    assert watch.silent_for_s(now_s) is None


def test_joint_io_orders_names_and_refuses_bad_fields():
    assert state_from_named(["b", "a"], [2.0, 1.0], [], ["a", "b"]) == (1.0, 2.0, 0.0, 0.0)
    assert state_from_named(["a"], [1.0], [3.0], ["a"]) == (1.0, 3.0)
    for names, q, qd, match in ((["c"], [1.0], [], "unknown"), (["a", "a"], [1, 1], [],
                                                                   "unknown|repeat"),
                                (["a"], [1.0, 2.0], [], "positions"),
                                (["a"], [1.0], [1.0, 2.0], "velocities"),
                                (["a"], [math.nan], [], "non-finite"),
                                ([], [], [], "missing")):
        with pytest.raises(StateError, match=match):
            state_from_named(names, q, qd, ["a"] if names != ["a", "a"] else ["a", "b"])


def test_state_limits_clamp_holds_and_refuse_implausible_states(lattice):
    limits = StateLimits.from_tables(lattice)
    assert limits.hold_position((1e20,)) == (limits.position_hi[0],)
    assert lattice.grid.cell_of((limits.position_hi[0], 0.0)) == 0     # the edge: no cell
    assert limits.safe_hold_position((1e20,)) == (limits.hold_hi[0],)
    assert limits.position_lo[0] < limits.hold_lo[0] < limits.hold_hi[0] < limits.position_hi[0]
    assert lattice.grid.cell_of((limits.hold_hi[0], 0.0)) != 0
    assert limits.safe_hold_position((math.nan,)) == (0.5 * (limits.hold_lo[0]
                                                             + limits.hold_hi[0]),)
    assert "plausible" in limits.implausible((1e20, 0.0))
    assert limits.implausible((0.0, 0.0)) is None


# ----------------------------------------------------------------------------- sparse swath
@pytest.fixture(scope="module")
def l_shaped_puma_tables():
    """Sparse PUMA tables around an L of two straight segments at rest (about a thousand
    6-D cells, seconds to compile): the middle of the swath's box is in no cell, as in the
    thin tubes of the PUMA's default swath."""
    start = np.array([-0.2, 1.0, -1.2])
    corner, end = start + [0.4, 0.0, 0.0], start + [0.4, 0.4, 0.0]
    f = np.linspace(0.0, 1.0, 9)[:, None]
    path = np.vstack([start + f * (corner - start), corner + f * (end - corner)])
    samples = np.hstack([path, np.zeros_like(path)])
    rest = np.array([list(start) + [0.0] * 3, list(end) + [0.0] * 3])
    tables = compile_small_puma_swath(samples, rest)
    return tables, tuple(start), tuple(end)


def test_lost_outside_a_sparse_swath_is_held_in_its_nearest_rest_cell(l_shaped_puma_tables):
    """Found in the PUMA demo: the straight-line search towards the box's middle missed the
    thin tube, the arm was held outside (cell 0) while the status said "back inside", and
    every later target was refused."""
    tables, start, end = l_shaped_puma_tables
    grid, rest = tables.grid, (0.0,) * 3
    sup = Supervisor.from_tables(tables)
    limits = sup.limits
    sup.started()
    assert any(type(a) is ReleaseRequest for a in sup.on_target(0, end + rest, "t", 0.0))
    sup.on_handoff(0, 0.0)
    assert sup.gate.owner
    # The far corner of the L, at rest: plausible, inside the box, in no cell; and no point on
    # the straight line to the box's middle is in a cell either (the case to cover).
    outside = (start[0], end[1], start[2])
    assert grid.cell_of(outside + rest) == 0 and limits.implausible(outside + rest) is None
    middle = [0.5 * (lo + hi) for lo, hi in zip(limits.position_lo, limits.position_hi)]
    line = [tuple(a + k / 64 * (m - a) for a, m in zip(outside, middle)) for k in range(65)]
    assert all(grid.cell_of(q + rest) == 0 for q in line)

    actions = sup.on_state(10_000_000, outside + rest, 0.01)
    lost = [a.payload for a in actions if type(a) is Status][-1]
    hold = [a for a in actions if type(a) is Handoff][-1].target
    assert lost["event"] == "lost" and lost["phase"] == "outside_swath"
    assert "back inside the swath" in lost["message"]
    assert tuple(lost["hold"]) == hold and hold[3:] == rest
    assert grid.cell_of(hold) != 0 and sup.holds_in_a_cell(hold)
    # The nearest rest cell: no rest cell centre is nearer (in the swath cells' median sides).
    centres = grid.centres()[1:]
    at_rest = grid.cells_of(np.hstack([centres[:, :3], np.zeros((len(centres), 3))]))
    rest_centres = centres[at_rest == np.arange(1, len(centres) + 1), :3]
    scale = np.median(grid.widths()[1:, :3], axis=0)      # the swath cells' median side
    distance = np.max(np.abs(rest_centres - outside) / scale, axis=1)
    assert np.max(np.abs(np.array(hold[:3]) - outside) / scale) == pytest.approx(distance.min())
    for j in range(3):
        assert limits.hold_lo[j] <= hold[j] <= limits.hold_hi[j]
    # From the hold the controller takes targets again.
    sup.core.clear_target()
    assert sup.core.set_target(start + rest).value == "accepted"
    assert sup.core.decide(hold).phase.value == "moving"


def test_on_lost_target_hands_fine_motion_the_target(l_shaped_puma_tables):
    """``on_lost: target``: a loss hands fine motion the accepted target (phase recovering),
    not a hold; an unknown rule is refused with the choices."""
    tables, start, end = l_shaped_puma_tables
    rest = (0.0,) * 3
    with pytest.raises(ConfigError, match="expected one of"):
        Supervisor.from_tables(tables, on_lost="panic")
    sup = Supervisor.from_tables(tables, on_lost="target")
    sup.started()
    sup.on_target(0, end + rest, "t", 0.0)
    sup.on_handoff(0, 0.0)
    actions = sup.on_state(10_000_000, (start[0], end[1], start[2]) + rest, 0.01)
    lost = [a.payload for a in actions if type(a) is Status][-1]
    handoff = [a for a in actions if type(a) is Handoff][-1]
    assert lost["event"] == "lost" and lost["phase"] == "recovering"
    assert lost["level"] == "warn" and "to the target" in lost["message"]
    assert handoff.target == end + rest == tuple(lost["hold"])
    assert not sup.gate.owner and StatusPhase.RECOVERING in TERMINAL_PHASES


def test_a_target_received_while_the_arm_is_outside_is_deferred_until_it_is_back(lattice):
    """Found in the soak: targets that came while fine motion was still bringing the arm
    back into the swath were taken up outside and lost at once (issue 19: 9 of 23 failures).
    Now such a target is deferred (status ``deferred``, reason ``outside_swath``), asks for
    control at the first state back inside, and is reached from there; only after
    ``return_wait_s`` of plant time is it taken up where the arm is (then lost, with the
    reason). A target that can never start is still refused at once."""
    loop = Loop(lattice)
    limits = loop.sup.limits
    loop.target(12 * LATTICE_H_X, "t")
    assert loop.run_until(lambda: len(loop.events("t")) >= 3)
    outside = (limits.position_hi[0] + 0.1, 0.0)
    hold = [a for a in loop.step(state=outside) if type(a) is Handoff][-1].target
    assert loop.events("t")[-1] == "lost" and not loop.sup.gate.owner
    # Still outside (fine motion is on its way back): the new target waits, says why.
    received = loop.target(0.0, "n")
    assert not any(type(a) is ReleaseRequest for a in received)
    deferred = loop.statuses("n")[-1]
    assert loop.events("n") == ["target_received", "deferred"]
    assert deferred["phase"] == "pending" and deferred["reason"] == "outside_swath"
    assert deferred["level"] == "warn" and "outside the swath" in deferred["message"]
    for _ in range(5):                                    # half of return_wait_s: still waits
        assert not any(type(a) is ReleaseRequest for a in loop.step(state=outside))
    assert loop.events("n") == ["target_received", "deferred"]     # reported once
    # Back inside: control is asked for at that state, and the target is reached from there.
    loop.state = hold
    assert any(type(a) is ReleaseRequest for a in loop.step(state=hold))
    assert loop.run_until(lambda: "arrived" in loop.events("n"))
    assert "lost" not in loop.events("n") and loop.sup.deferrals == 1
    # A target that can never start (in no cell): refused at once, not deferred.
    loop.target(outside[0], "never")
    assert loop.events("never") == ["rejected"]
    assert loop.statuses("never")[-1]["reason"] == "outside_swath"
    # Never back: after return_wait_s of plant time it is taken up where the arm is, and
    # lost there (reported with the reason); the wall clock alone does not end the wait.
    loop.target(12 * LATTICE_H_X, "far")
    assert loop.run_until(lambda: len(loop.events("far")) >= 3)
    loop.step(state=outside)
    loop.target(0.0, "stuck")
    assert loop.statuses("stuck")[-1]["reason"] == "outside_swath"
    assert not any(type(a) is ReleaseRequest
                   for a in loop.feed(loop.sup.tick(loop.now_s + 100.0)))
    waited = []
    for _ in range(int(round(loop.sup.return_wait_s / LATTICE_DT_S))):
        waited += loop.step(state=outside)
    assert [type(a) for a in waited].count(ReleaseRequest) == 1
    assert any(type(a) is ReleaseRequest for a in waited[-3:])      # at return_wait_s, not before
    loop.step(state=outside)
    loop.step(state=outside)
    assert loop.statuses("stuck")[-1]["phase"] == "outside_swath"
    _assert_invariants(loop)


def test_a_target_is_deferred_from_a_cell_with_no_schedule_to_it(tmp_path):
    """Recovering towards an earlier target, the arm can be in a cell from which the new
    target has no schedule: deferred (reason ``unreachable``), and started once it can."""
    target = (12 * LATTICE_H_X, 0.0)
    tables = load_tables(make_lattice_tables(tmp_path / "walled.npz",
                                             unreachable_target=target))
    loop = Loop(tables)
    walled_in = -12 * LATTICE_H_X                      # a start cell walled off from target
    assert loop.sup.core.start_status((walled_in, 0.0), target).value == "unreachable"
    loop.step(state=(walled_in, 0.0))
    loop.target(target[0], "w")
    assert loop.events("w") == ["target_received", "deferred"]
    assert loop.statuses("w")[-1]["reason"] == "unreachable"
    assert not loop.of(ReleaseRequest)
    # The arm is the target's own cell now (fine motion brought it): it starts, and arrives.
    assert loop.sup.core.start_status(target, target).value == "startable"
    loop.state = target
    assert any(type(a) is ReleaseRequest for a in loop.step(state=target))
    assert loop.run_until(lambda: "arrived" in loop.events("w"))
    _assert_invariants(loop)


def test_the_period_budget_counts_overruns_and_keeps_the_worst():
    from cell_controller.core.period_budget import PeriodBudget

    budget = PeriodBudget(0.01)
    assert [budget.record(t) for t in (0.004, 0.0101, 0.01, 0.03)] == [False, True, False, True]
    assert (budget.calls, budget.overruns, budget.worst_s) == (4, 2, 0.03)
    assert budget.summary() == {"state_callbacks": "4", "period_overruns": "2",
                                "worst_callback_ms": "30.000", "period_ms": "10.000"}
    for bad in (0.0, -1.0, float("nan"), "0.01"):
        with pytest.raises(ConfigError, match="period_s"):
            PeriodBudget(bad)
