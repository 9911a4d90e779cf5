"""A replay's success in the simulated scene (the demo's own test, controller.experiments.scoring), measured by the
service while it runs and given with its task_finished or task_failed event. Only where the arm is simulated in
one of the demo's scenes; the world is sampled on a thread of its own, never on the loop's."""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

from controller.experiments.scoring import TaskMonitor

log = logging.getLogger("wmra.scene")

SCENE_TASKS = {"drinking": "drink water", "pouring": "pour water"}   # the demo's test each scene scores with
RATE_HZ = 10.0


class _ServedWorld:
    """The simulated world as TaskMonitor reads it: the scene's fixed dimensions, the rest asked of the driver."""

    def __init__(self, world, scene: str) -> None:
        from drivers.sim.world import scene_layout

        self._world = world
        self.layout = scene_layout(scene)

    def object_pose(self, name: str, frame: str = "base"):
        return self._world.object_pose(name, frame)

    def straw_tip_position(self, frame: str = "base"):
        return self._world.straw_tip_position(frame)

    def mouth_position(self, frame: str = "base"):
        return self._world.mouth_position(frame)


class SceneScores:
    """The SceneScore of each run in progress, by run id (begun when its trajectory starts, ended by its event)."""

    def __init__(self, driver, scene: str) -> None:
        self.driver, self.scene = driver, scene
        self._runs: dict[str, SceneScore] = {}
        self._lock = threading.Lock()

    def begin(self, run_id: str, running: Callable[[], bool]) -> None:
        score = SceneScore(self.driver.world, self.scene, lambda: self.driver.held_object).start()
        with self._lock:
            self._runs[run_id] = score
        if not running():   # over already, its event perhaps gone out without the figures
            if self.end(run_id) is not None:
                score.cancel()

    def end(self, run_id: str | None) -> "SceneScore | None":
        with self._lock:
            return self._runs.pop(run_id, None)


class SceneScore:
    """Samples the world at RATE_HZ from `start` until `finish`, which returns the scene's figures."""

    def __init__(self, world, scene: str, held_object=None) -> None:
        self.scene = scene
        self._world = _ServedWorld(world, scene)
        self._held = held_object
        self._monitor = TaskMonitor(SCENE_TASKS[scene], period_s=1.0 / RATE_HZ)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, name="wmra-scene-score", daemon=True)

    def start(self) -> "SceneScore":
        self._thread.start()
        return self

    def _sample(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set():
            try:
                self._monitor.sample(self._world, time.monotonic() - t0)
            except Exception:  # noqa: BLE001 - a world that cannot be read ends the scoring, never the service
                log.exception("scene scoring: the world cannot be read")
                return
            self._stop.wait(1.0 / RATE_HZ)

    def cancel(self) -> None:
        """Stop sampling, without a verdict."""
        self._stop.set()

    def finish(self) -> dict[str, Any]:
        """Stop sampling; the scene's verdict and figures (the world as it is now is the final state)."""
        self._stop.set()
        self._thread.join(2.0)
        held = self._held() if callable(self._held) else None
        return {"scene": self.scene, **self._monitor.result(self._world, held)}
