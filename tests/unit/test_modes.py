import pytest

from controller.api.messages import MODES
from controller.modes import (ACCEPTS_JOYSTICK, MOVING_ON_COMMAND, TRANSITIONS, Event, Mode, ModeMachine,
                              TransitionError)


def test_mode_strings_are_the_public_ones():
    assert tuple(m.value for m in Mode) == MODES == (
        "disconnected", "idle", "teaching", "recording", "replaying", "following", "stopping", "estopped", "fault")


def test_starts_disconnected_and_connecting_gives_idle_not_motion():
    m = ModeMachine()
    assert m.mode is Mode.DISCONNECTED
    assert m.handle(Event.CONNECTED).mode is Mode.IDLE
    assert m.mode not in MOVING_ON_COMMAND


def test_teaching_recording_replay_cycle():
    m = ModeMachine(Mode.IDLE)
    assert m.handle(Event.JOYSTICK).mode is Mode.TEACHING
    assert m.handle(Event.RECORD_START).mode is Mode.RECORDING
    assert m.handle(Event.JOYSTICK).mode is Mode.RECORDING
    assert m.handle(Event.RECORD_STOP).mode is Mode.TEACHING
    assert m.handle(Event.STOP).mode is Mode.STOPPING
    assert m.handle(Event.STOPPED).mode is Mode.IDLE
    assert m.handle(Event.TASK).mode is Mode.REPLAYING
    assert m.handle(Event.JOYSTICK).mode is Mode.TEACHING  # joystick preempts a replay


def test_key_points_are_followed_in_their_own_mode_which_the_joystick_and_a_stop_preempt():
    m = ModeMachine(Mode.IDLE)
    assert m.handle(Event.FOLLOW).mode is Mode.FOLLOWING
    assert m.handle(Event.TASK_DONE).mode is Mode.IDLE
    assert m.handle(Event.FOLLOW).mode is Mode.FOLLOWING
    assert m.handle(Event.JOYSTICK).mode is Mode.TEACHING
    assert m.handle(Event.FOLLOW).mode is Mode.FOLLOWING
    assert m.handle(Event.STOP).mode is Mode.STOPPING
    for mode in (Mode.RECORDING, Mode.REPLAYING, Mode.FOLLOWING, Mode.STOPPING, Mode.ESTOPPED, Mode.FAULT):
        assert not ModeMachine(mode).can(Event.FOLLOW), mode


@pytest.mark.parametrize("mode", list(Mode))
def test_estop_from_anywhere_is_latched_until_resume(mode):
    m = ModeMachine(mode)
    t = m.handle(Event.ESTOP, "button")
    assert m.mode is Mode.ESTOPPED and t.previous is mode and t.reason == "button"
    for event in (Event.JOYSTICK, Event.TASK, Event.FOLLOW, Event.RECORD_START, Event.STOPPED, Event.CONNECTED,
                  Event.FAULT):
        with pytest.raises(TransitionError):
            m.handle(event)
        assert m.mode is Mode.ESTOPPED
    assert m.handle(Event.RESUME).mode is Mode.IDLE


@pytest.mark.parametrize("mode", [m for m in Mode if m is not Mode.ESTOPPED])
def test_fault_from_anywhere_is_left_only_by_resume(mode):
    m = ModeMachine(mode)
    assert m.handle(Event.FAULT).mode is Mode.FAULT
    for event in (Event.JOYSTICK, Event.TASK, Event.FOLLOW, Event.STOPPED, Event.CONNECTED, Event.TASK_DONE):
        assert not m.can(event)
    assert m.handle(Event.RESUME).mode is Mode.IDLE


def test_no_mode_that_cannot_move_is_left_for_a_moving_one_except_by_the_user():
    # stopping, estopped, fault, disconnected never go straight to a moving mode
    for (mode, event), target in TRANSITIONS.items():
        if mode in (Mode.STOPPING, Mode.ESTOPPED, Mode.FAULT, Mode.DISCONNECTED):
            assert target not in MOVING_ON_COMMAND, (mode, event, target)
    assert Mode.STOPPING not in ACCEPTS_JOYSTICK and Mode.ESTOPPED not in ACCEPTS_JOYSTICK


def test_a_stop_is_accepted_in_every_mode_that_moves():
    for mode in MOVING_ON_COMMAND | {Mode.IDLE, Mode.STOPPING}:
        assert ModeMachine(mode).can(Event.STOP)


def test_refusal_names_the_modes_that_would_accept():
    m = ModeMachine(Mode.ESTOPPED)
    with pytest.raises(TransitionError, match="'task' is not possible in mode 'estopped'.*idle"):
        m.handle(Event.TASK)
