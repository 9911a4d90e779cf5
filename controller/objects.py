"""The object poses the service knows (base frame, x y z qx qy qz qw): those published on wmra/<arm>/objects, as a
perception client does, win over those the driver perceives (the simulated world, `drivers.base.PerceivesObjects`);
the user's mouth comes from `[safety] mouth_m` or the world at start, and any published one replaces it."""

from __future__ import annotations

import logging
import threading
from typing import Mapping, Sequence

import numpy as np

from drivers.base import ArmDriver, PerceivesObjects

log = logging.getLogger("wmra.service")


def _point(xyz: Sequence[float]) -> np.ndarray:
    return np.array([*xyz, 0.0, 0.0, 0.0, 1.0], dtype=float)


class ObjectPoses:
    """Thread-safe: the loop, the query handlers and the subscriber share it."""

    def __init__(self, driver: ArmDriver, mouth_m: Sequence[float] = ()) -> None:
        self.driver = driver
        self._lock = threading.Lock()
        self._published: dict[str, np.ndarray] = {}
        self._source: dict[str, str] = {}    # where each held pose came from
        if mouth_m:
            if len(mouth_m) != 3 or not all(isinstance(v, (int, float)) for v in mouth_m):
                raise ValueError(f"[safety] mouth_m must be [x, y, z] in metres, got {mouth_m!r}")
            self._published["mouth"], self._source["mouth"] = _point(mouth_m), "configured"
        mouth = self.perceived().get("mouth")
        if mouth is not None:
            self._published["mouth"], self._source["mouth"] = mouth, "perceived at start"

    def update(self, poses: Mapping[str, np.ndarray]) -> None:
        """Poses a client published."""
        with self._lock:
            self._published.update({k: np.asarray(v, float) for k, v in poses.items()})
            self._source.update({k: "published" for k in poses})

    def sources(self, names) -> dict[str, str]:
        """Where each of `names` (known objects) has its pose from: published (on wmra/<arm>/objects), perceived
        (the driver's world, now), perceived at start or configured (the mouth)."""
        with self._lock:
            held = dict(self._source)
        return {name: held.get(name, "perceived") for name in names}

    def published(self) -> dict[str, np.ndarray]:
        with self._lock:
            return dict(self._published)

    def perceived(self) -> dict[str, np.ndarray]:
        """What the driver perceives; none where it perceives nothing or cannot answer (not connected)."""
        if not isinstance(self.driver, PerceivesObjects):
            return {}
        try:
            return {name: np.asarray(pose, float) for name, pose in self.driver.object_poses().items()}
        except Exception:  # noqa: BLE001 - a world that cannot answer leaves the published poses
            log.exception("reading the simulated world's objects failed")
            return {}

    def known(self) -> dict[str, np.ndarray]:
        """Every object's pose: the published ones, then the perceived ones not published."""
        known = self.published()
        for name, pose in self.perceived().items():
            known.setdefault(name, pose)
        return known

    def mouth_m(self) -> np.ndarray | None:
        mouth = self.published().get("mouth")
        return None if mouth is None else mouth[:3].copy()
