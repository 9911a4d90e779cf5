"""The control loop's settings (from `[control]`, `[teleop]` and `[replay]`) and its counters."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class LoopSettings:
    rate_hz: float = 100.0
    joystick_timeout_s: float = 0.2
    stopped_speed_rad_s: float = math.radians(0.5)
    teleop_damping: float = 0.03
    preempt_linear_m_s: float = 0.01
    preempt_angular_rad_s: float = 0.05
    preempt_fingers_1_s: float = 0.05
    tracking_gain_1_s: float = 4.0
    replay_start_tolerance_rad: float = 0.05
    realtime_priority: int = 0   # SCHED_FIFO priority of the loop thread; 0: normal scheduling
    spin_max_s: float = 0.0      # cap of the learned wake margin spun before each deadline; 0: sleep only

    def __post_init__(self) -> None:
        # Bounded: the spin takes a CPU that the service's other threads (zenoh's, the planner's result thread) need
        # on a small machine, so at least three quarters of every period stay free of it.
        quarter_period_s = 0.25 / self.rate_hz
        if not 0.0 <= self.spin_max_s <= quarter_period_s:
            raise ValueError(f"[control] spin_max_ms must be between 0 and a quarter of the period "
                             f"({quarter_period_s * 1e3:g} ms at {self.rate_hz:g} Hz), got {self.spin_max_s * 1e3:g}")

    @classmethod
    def from_config(cls, config) -> "LoopSettings":
        c, t, r = config.settings.control, config.settings.teleop, config.settings.replay
        return cls(rate_hz=float(c.rate_hz), joystick_timeout_s=float(c.joystick_timeout_ms) / 1000.0,
                   stopped_speed_rad_s=math.radians(float(c.stopped_speed_deg_s)),
                   teleop_damping=float(t.damping), preempt_linear_m_s=float(t.preempt_linear_m_s),
                   preempt_angular_rad_s=float(t.preempt_angular_rad_s),
                   preempt_fingers_1_s=float(t.preempt_fingers_1_s),
                   tracking_gain_1_s=float(r.tracking_gain_1_s),
                   realtime_priority=int(c.realtime_priority),
                   spin_max_s=float(c.spin_max_ms) / 1000.0)


@dataclass
class LoopStats:
    periods: int = 0
    wakeups_for_estop: int = 0
    wakeups_for_stop: int = 0
    driver_errors: int = 0
    stops: int = 0          # e-stops and faults handled: a resume under way is refused when this changes
