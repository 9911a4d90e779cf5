"""`srv/keypoints`: the service's key points (controller.keypoints): add the arm's current pose, list, clear, and
follow them (or a list given in the request), optionally recording the motion as a demonstration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from controller.api.messages import RECORDING_NAME, MessageError, decode, encode
from controller.keypoints import KeyPoint, keypoint_from_dict, keypoints_from_list, speed_fraction

KEYPOINT_ACTIONS = ("add", "list", "clear", "follow")
DEFAULT_SPEED = 0.5          # a follow's speed, as a fraction of the safety profile, unless the request says


@dataclass(frozen=True)
class FollowRecording:
    task: str
    phrases: tuple[str, ...] = ()
    name: str | None = None


@dataclass(frozen=True)
class KeypointsRequest:
    """`add` (with `label`, `hold_s`, `speed`, `through`, `straight` for the new point), `list`, `clear`, or
    `follow` (at `speed`, the stored key points unless `keypoints` are given, recorded when `record` is)."""

    action: str
    label: str = ""
    hold_s: float = 0.0
    speed: float | None = None
    keypoints: tuple[KeyPoint, ...] = ()
    record: FollowRecording | None = None
    through: bool = False
    straight: bool = False

    def encode(self) -> bytes:
        data: dict[str, Any] = {"action": self.action}
        if self.action == "add":
            data.update(label=self.label, hold_s=self.hold_s, through=self.through, straight=self.straight)
        if self.speed is not None:
            data["speed"] = self.speed
        if self.keypoints:
            data["keypoints"] = [k.to_dict() for k in self.keypoints]
        if self.record is not None:
            data["record"] = {"task": self.record.task, "phrases": list(self.record.phrases),
                              **({"name": self.record.name} if self.record.name else {})}
        return encode(data)


def parse_keypoints_request(payload: bytes) -> KeypointsRequest:
    what = "srv/keypoints"
    data = decode(payload, what)
    action = data.get("action")
    if action not in KEYPOINT_ACTIONS:
        raise MessageError(f"{what}: field 'action' must be one of {', '.join(KEYPOINT_ACTIONS)}, got {action!r}")
    allowed = {"add": {"label", "hold_s", "speed", "through", "straight"}, "list": set(), "clear": set(),
               "follow": {"speed", "keypoints", "record"}}[action] | {"v", "action"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise MessageError(f"{what}: field {unknown[0]!r} does not belong to action '{action}'")
    try:
        if action == "add":
            # the pose comes from the arm; the rest is checked as a key point file's would be
            point = keypoint_from_dict({"pose": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "fingers": 0.0,
                                        **{k: data[k] for k in ("label", "hold_s", "speed", "through", "straight")
                                           if k in data}}, what)
            return KeypointsRequest("add", point.label, point.hold_s, point.speed, through=point.through,
                                    straight=point.straight)
        if action != "follow":
            return KeypointsRequest(action)
        speed = speed_fraction(data["speed"], f"{what}: field 'speed'") if data.get("speed") is not None else None
        points = tuple(keypoints_from_list(data["keypoints"], f"{what}: field 'keypoints'")) \
            if data.get("keypoints") is not None else ()
    except ValueError as e:
        raise MessageError(str(e)) from None
    record = None
    if data.get("record") is not None:
        r = data["record"]
        if not isinstance(r, dict) or not isinstance(r.get("task"), str) or not r["task"].strip():
            raise MessageError(f"{what}: field 'record' must be an object with a non-empty 'task'")
        phrases = r.get("phrases", [])
        if not isinstance(phrases, list) or not all(isinstance(p, str) and p.strip() for p in phrases):
            raise MessageError(f"{what}: field 'record': 'phrases' must be a list of non-empty strings")
        name = r.get("name")
        if name is not None and not (isinstance(name, str) and RECORDING_NAME.fullmatch(name)):
            raise MessageError(f"{what}: field 'record': 'name' must be a file name of letters, digits, '_', '.' "
                               f"and '-'")
        record = FollowRecording(r["task"].strip(), tuple(phrases), name)
    return KeypointsRequest("follow", speed=speed, keypoints=points, record=record)
