"""What the control loop publishes: each period's state message, and its timing and counters."""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from controller.api.messages import StateMessage
from controller.loop_settings import LoopSettings, LoopStats
from controller.modes import Mode
from controller.motions.joystick import JoystickInput
from controller.output import FilteredOutput
from controller.pacing import DeadlinePacer, PeriodLog
from drivers.base import ArmState


class LoopView(Protocol):
    """What the report reads of the control loop."""

    mode: Mode
    task: str | None
    primitive: int | None
    run_id: str | None
    recording: str | None
    output: FilteredOutput
    stats: LoopStats
    settings: LoopSettings
    pacer: DeadlinePacer
    periods: PeriodLog
    joystick_input: JoystickInput


def state_message(loop: LoopView, state: ArmState) -> StateMessage:
    """The period's state; the loop's timing rides along once every `rate_hz` periods (once a second)."""
    once_a_second = loop.stats.periods % int(round(loop.settings.rate_hz)) == 0
    # Every field is built before `t` is stamped (the timing takes about 0.5 ms), so `t` is the moment the message
    # leaves the loop: only its encoding and zenoh's delivery follow it.
    fields = dict(
        seq=int(state.seq), mode=loop.mode.value, q=_floats(state.q_rad), dq=_floats(state.dq_rad_s),
        pose=_floats(state.ee_pose), fingers=_floats(state.fingers), task=loop.task, primitive=loop.primitive,
        run=loop.run_id, recording=loop.recording, faults=list(state.faults), cmd=_floats(loop.output.command),
        sent=_floats(loop.output.sent), limits=list(loop.output.limited),
        loop=loop_timing(loop) if once_a_second else None,
        tau=None if state.tau_nm is None else _floats(state.tau_nm))
    return StateMessage(t=time.time(), **fields)


def loop_timing(loop: LoopView) -> dict:
    """Periods, jitter, wake margin, overruns, and the counts of what was woken for, dropped or failed."""
    stats, pacer = loop.stats, loop.pacer
    summary = loop.periods.summary()
    if not summary:
        return {"periods": stats.periods}
    return {"periods": stats.periods, **summary,
            "wake_margin_ms": pacer.margin.margin_s * 1e3, "spin_ms_mean": pacer.spin_ms_mean(),
            "overruns": pacer.overruns, "estop_wakeups": stats.wakeups_for_estop,
            "stop_wakeups": stats.wakeups_for_stop,
            "joystick_dropped": loop.joystick_input.dropped, "joystick_ignored": loop.joystick_input.ignored,
            "driver_errors": stats.driver_errors + loop.output.finger_errors, "spin_stalls": pacer.spin_stalls}


def _floats(values: Any) -> list[float]:
    return [float(x) for x in np.asarray(values, dtype=float).ravel()]
