"""One of the demo's scenes on a fresh simulated arm, on the simulator's batch clock, with the service's control loop
over it (its one safety filter, the user's mouth as the face zone in every scene, as `wmra serve` has it): what
the teacher's demonstrations and the replays both run on."""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from controller.experiments.scenes import ExperimentScene

SETTLE_S = 1.0          # after a motion, before the task monitor's verdict: the bottle settles where it was left
OBJECTS_SETTLE_S = 0.2  # after placing the objects, before anything moves


class SceneArm:
    """`with SceneArm(scene, spot, config) as arm:` the arm at home, the scene's objects at `spot_xy_m` (world
    frame), `arm.loop` (not yet ticked) with `config`'s safety profile and loop settings; `arm.events` holds what the
    loop published (time, kind and its plain fields). `record_sample` goes to the loop, for a recording."""

    def __init__(self, scene: ExperimentScene, spot_xy_m: tuple[float, float], config,
                 record_sample: Callable | None = None) -> None:
        from drivers.jaco.kinematics import jacobian
        from drivers.sim.driver import SimDriver

        from controller import safety
        from controller.experiments.scenes import arrange_world
        from controller.loop import ControlLoop
        from controller.loop_settings import LoopSettings

        self.scene = scene
        self.driver = SimDriver(clock="batch", scene=scene.name)
        self.driver.connect()
        try:
            self.world = self.driver.world
            arrange_world(self.world, scene, spot_xy_m)
            self.driver.advance(OBJECTS_SETTLE_S)
            self.limits = safety.limits_from_config(config.settings.safety, self.driver.info,
                                                    config.settings.control.rate_hz)
            self.events: list[dict[str, Any]] = []
            self.loop = ControlLoop(self.driver, self.limits, LoopSettings.from_config(config), jacobian,
                                    clock=lambda: self.driver.sim_time_s, publish_event=self._event,
                                    record_sample=record_sample)
            self.loop.mouth_m = self.world.mouth_position()
        except Exception:
            self.driver.disconnect()
            raise

    def __enter__(self) -> "SceneArm":
        return self

    def __exit__(self, *exc) -> None:
        self.driver.disconnect()

    def _event(self, kind: str, **fields) -> None:
        self.events.append({"t_s": round(self.driver.sim_time_s, 2), "event": kind,
                            **{k: v for k, v in fields.items() if isinstance(v, (str, int, float, bool, list))}})

    def step(self) -> None:
        """One control period: the loop's tick, then the simulator's."""
        self.loop.tick()
        self.driver.advance(self.driver.timing.control_period_s)

    def run(self, mode, monitor, timeout_s: float = math.inf, each: Callable[[float], None] | None = None) -> bool:
        """Control periods while the loop is in `mode` (at most `timeout_s` simulated), the task monitor sampling
        the world after each and `each(t_s)` called; whether the loop left the mode."""
        t0 = self.driver.sim_time_s
        while self.loop.mode is mode and self.driver.sim_time_s - t0 < timeout_s:
            self.step()
            t = self.driver.sim_time_s - t0
            monitor.sample(self.world, t)
            if each is not None:
                each(t)
        return self.loop.mode is not mode

    def verdict(self, monitor) -> dict[str, Any]:
        """The arm stopped and the bottle settled (SETTLE_S): the task monitor's verdict."""
        self.driver.send_joint_velocity(np.zeros(6))
        self.driver.advance(SETTLE_S)
        return monitor.result(self.world, self.driver.held_object)
