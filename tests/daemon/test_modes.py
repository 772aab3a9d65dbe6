"""The mode state machine: explicit transitions and, under any sequence of commands and
hazards, its safety invariants (hypothesis)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from daemon.runtime.modes import Hazard, Mode, ModeError, ModeMachine

STALE = Hazard("stale_frame", "stale frame from camera i (60 ms old)")
FAULT = Hazard("device_fault", "device fault on upper: no reply", latched=True)


def test_start_up_is_idle_and_a_goal_runs() -> None:
    m = ModeMachine()
    assert m.mode is Mode.IDLE and not m.moving_allowed
    assert m.on_cycle([]) is None
    t = m.on_goal([])
    assert (t.old, t.new, t.reason) == (Mode.IDLE, Mode.RUNNING, "new goal")


def test_transient_hold_resumes_after_the_healthy_cycles() -> None:
    m = ModeMachine(auto_resume_cycles=3)
    m.on_goal([])
    assert m.on_cycle([STALE]).new is Mode.HOLD
    assert m.on_cycle([]) is None and m.on_cycle([]) is None
    assert m.on_cycle([STALE]) is None  # the count starts again
    m.on_cycle([])
    m.on_cycle([])
    t = m.on_cycle([])
    assert t.new is Mode.RUNNING and t.reason.startswith("recovered")


def test_latched_hold_needs_resume_and_resume_is_refused_while_the_cause_persists() -> None:
    m = ModeMachine(auto_resume_cycles=1)
    m.on_goal([])
    m.on_cycle([FAULT])
    for _ in range(10):
        assert m.on_cycle([]) is None
    with pytest.raises(ModeError, match="cannot resume: device fault on upper"):
        m.on_resume([FAULT])
    assert m.on_resume([]).new is Mode.RUNNING


def test_estop_needs_an_explicit_resume_and_refuses_goals() -> None:
    m = ModeMachine()
    m.on_goal([])
    assert m.on_estop().new is Mode.ESTOP
    with pytest.raises(ModeError, match="resume first"):
        m.on_goal([])
    for _ in range(100):
        assert m.on_cycle([]) is None
    assert m.on_resume([]).new is Mode.RUNNING


def test_resume_without_goal_goes_idle() -> None:
    m = ModeMachine()
    m.on_estop()
    assert m.on_resume([]).new is Mode.IDLE


events = st.lists(
    st.one_of(
        st.tuples(st.just("cycle"), st.lists(st.sampled_from([STALE, FAULT]), max_size=2)),
        st.tuples(
            st.sampled_from(["goal", "stop", "estop", "fault", "resume"]),
            st.lists(st.sampled_from([STALE, FAULT]), max_size=2),
        ),
    ),
    max_size=60,
)


@given(events)
def test_invariants_under_any_sequence(sequence) -> None:
    m = ModeMachine(auto_resume_cycles=2)
    for kind, hazards in sequence:
        before = m.mode
        try:
            if kind == "cycle":
                m.on_cycle(hazards)
                if hazards:
                    assert m.mode is not Mode.RUNNING  # a hazard never leaves the rig running
            elif kind == "goal":
                m.on_goal(hazards)
            elif kind == "stop":
                m.on_stop()
            elif kind == "estop":
                m.on_estop()
                assert m.mode is Mode.ESTOP
            elif kind == "fault":
                m.on_fault("control step failed")
                assert m.mode is Mode.FAULT
            else:
                m.on_resume(hazards)
        except ModeError:
            assert m.mode is before  # a refused command changes nothing
        if m.mode is Mode.RUNNING:
            assert m.has_goal
        if before in (Mode.ESTOP, Mode.FAULT) and kind != "resume":
            assert m.mode in (Mode.ESTOP, Mode.FAULT)  # only a resume leaves them
