"""Key expressions of the wmra zenoh API. Every arm lives under `wmra/<arm>/`, so several arms can share one
zenoh network; `arm` is `jaco` unless configured otherwise."""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "wmra"
DEFAULT_ARM = "jaco"
# A key-expression chunk: no wildcards, separators or characters zenoh gives a meaning to.
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_name(name: str, what: str = "arm name") -> str:
    """A name used as one key-expression chunk (arm or client id); raises ValueError naming what is wrong."""
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise ValueError(f"{what} {name!r} must be letters, digits, '_' or '-' (it becomes one zenoh key chunk)")
    return name


@dataclass(frozen=True)
class ArmKeys:
    """All key expressions of one arm."""

    arm: str = DEFAULT_ARM

    def __post_init__(self) -> None:
        check_name(self.arm)

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.arm}"

    # Published by the service.
    @property
    def state(self) -> str:
        return f"{self.prefix}/state"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    # Subscribed by the service.
    @property
    def joystick(self) -> str:
        return f"{self.prefix}/cmd/joystick"

    @property
    def stop(self) -> str:
        return f"{self.prefix}/cmd/stop"

    @property
    def estop(self) -> str:
        return f"{self.prefix}/cmd/estop"

    @property
    def objects(self) -> str:
        return f"{self.prefix}/objects"

    # Queryables of the service.
    def srv(self, name: str) -> str:
        if name not in SERVICES:
            raise ValueError(f"unknown service {name!r}; known: {', '.join(SERVICES)}")
        return f"{self.prefix}/srv/{name}"

    # Liveliness tokens: a joystick client declares `clients/<id>` and puts the same id in its messages, so the
    # service can tell when the client that owns the motion disappears (process killed, link lost).
    def client_token(self, client_id: str) -> str:
        return f"{self.prefix}/clients/{check_name(client_id, 'client id')}"

    @property
    def client_tokens(self) -> str:
        return f"{self.prefix}/clients/*"

    def client_id_of(self, token_key: str) -> str | None:
        head = f"{self.prefix}/clients/"
        return token_key[len(head):] if token_key.startswith(head) else None


SERVICES = ("resume", "task", "record", "tasks", "status", "keypoints")
