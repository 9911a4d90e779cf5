"""zenoh session configuration: loopback only unless remote access is explicitly enabled.

zenoh's own defaults listen on every interface and scout by UDP multicast (docs/reference.md, section 6), so
every config built here turns scouting off (multicast and gossip) and names its endpoints explicitly. Without
`remote_access`, every endpoint must be `tcp/127.0.0.1:PORT`. With it, endpoints must be `tls/...` and both
TLS certificates and user/password authentication must be configured, so that only authorised clients can
command the arm. The service runs in router mode so that clients connected to it reach one another.
"""

from __future__ import annotations

import json
import logging
import os
import re
import threading
from dataclasses import dataclass, field
from typing import Any, Callable

log = logging.getLogger("wmra.zenoh")

# zenoh's runtimes for this process, read once when its first session opens (RON, `ZENOH_RUNTIME`). By default
# a received sample passes through three threads before a subscriber sees it: the "rx" runtime's two workers (one
# reads the socket and wakes the other) and the "app" worker. Handing "rx" over to "app" leaves one thread, which
# reads, routes and (with `subscribe`) runs the callback: each thread wake-up avoided shortens delivery where idle
# cores sleep between messages (docs/benchmarks.md, "Controller service"). A value the user sets in the environment
# wins.
RUNTIME_PARAMETERS = "(rx: (handover: app))"

_LOOPBACK = re.compile(r"^tcp/127\.0\.0\.1:(\d{1,5})$")
_TLS = re.compile(r"^tls/[^/\s]+:(\d{1,5})$")


@dataclass(frozen=True)
class RemoteAccess:
    """The opt-in for clients on other machines: zenoh TLS plus user/password authentication.

    On the service (router) side: `listen_certificate`, `listen_private_key` and `dictionary_file` (lines
    `user:password`). On a client: `root_ca_certificate`, `user` and `password`."""

    root_ca_certificate: str = ""
    listen_certificate: str = ""
    listen_private_key: str = ""
    dictionary_file: str = ""
    user: str = ""
    password: str = ""


@dataclass(frozen=True)
class SessionSettings:
    mode: str = "client"                     # "router" for the service, "client" or "peer" for clients
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    remote: RemoteAccess | None = None       # None: loopback only
    extra: dict[str, Any] = field(default_factory=dict)


def check_endpoint(endpoint: str, remote: bool, where: str) -> str:
    """An endpoint this project may use; raises ValueError naming it and why not."""
    if not isinstance(endpoint, str):
        raise ValueError(f"{where}: endpoint {endpoint!r} must be a string")
    m = _LOOPBACK.match(endpoint) or (_TLS.match(endpoint) if remote else None)
    if m is None:
        allowed = "tls/HOST:PORT (remote access is on)" if remote else "tcp/127.0.0.1:PORT (loopback only)"
        raise ValueError(f"{where}: endpoint {endpoint!r} is not allowed; use {allowed}")
    if not 0 <= int(m.group(1)) <= 65535:
        raise ValueError(f"{where}: endpoint {endpoint!r} has an invalid port")
    return endpoint


def config_dict(settings: SessionSettings) -> dict[str, Any]:
    """The zenoh configuration as a plain dict (what `zenoh.Config.from_json5` receives)."""
    if settings.mode not in ("router", "peer", "client"):
        raise ValueError(f"zenoh mode {settings.mode!r} must be router, peer or client")
    remote = settings.remote is not None
    listen = [check_endpoint(e, remote, "zenoh listen") for e in settings.listen]
    connect = [check_endpoint(e, remote, "zenoh connect") for e in settings.connect]
    if settings.mode == "client" and not connect:
        raise ValueError("a zenoh client needs at least one connect endpoint")
    session: dict[str, Any] = {
        "mode": settings.mode,
        "scouting": {"multicast": {"enabled": False, "listen": False}, "gossip": {"enabled": False}},
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
    }
    if remote:
        session["transport"] = _remote_transport(settings.remote, settings.mode)
    session.update(settings.extra)
    return session


def _remote_transport(r: RemoteAccess, mode: str) -> dict[str, Any]:
    if mode == "router":
        missing = [n for n in ("listen_certificate", "listen_private_key", "dictionary_file") if not getattr(r, n)]
        tls = {"listen_certificate": r.listen_certificate, "listen_private_key": r.listen_private_key}
        auth = {"dictionary_file": r.dictionary_file}
        if r.user:
            auth.update(user=r.user, password=r.password)
    else:
        missing = [n for n in ("root_ca_certificate", "user", "password") if not getattr(r, n)]
        tls = {"root_ca_certificate": r.root_ca_certificate}
        auth = {"user": r.user, "password": r.password}
    if missing:
        raise ValueError(f"remote access needs {', '.join(missing)} (TLS and user/password authentication)")
    if r.root_ca_certificate and "root_ca_certificate" not in tls:
        tls["root_ca_certificate"] = r.root_ca_certificate
    return {"link": {"tls": tls}, "auth": {"usrpwd": auth}}


def zenoh_config(settings: SessionSettings):
    import zenoh

    return zenoh.Config.from_json5(json.dumps(config_dict(settings)))


def open_session(settings: SessionSettings):
    import zenoh

    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME_PARAMETERS)
    return zenoh.open(zenoh_config(settings))


def subscribe(session, key_expr: str, callback: Callable[[Any], None], *, liveliness: bool = False):
    """Declare a subscriber (or, with `liveliness`, a liveliness subscriber) whose callback runs on zenoh's
    receive thread, without zenoh-python's default hand-off to a Python thread of its own: one thread wake-up
    less per sample (see `RUNTIME_PARAMETERS`).

    The callback then holds up every other sample of the session while it runs. It must be short and must
    never wait for zenoh (no `get`, no blocking put); queryables, which may do more, keep the default."""
    import zenoh

    declarer = session.liveliness() if liveliness else session
    return declarer.declare_subscriber(key_expr, zenoh.handlers.Callback(callback, indirect=False))


def settings_from_config(zenoh, role: str, *, listen: list[str] | None = None,
                         connect: list[str] | None = None) -> SessionSettings:
    """Session settings from the `[zenoh]` settings (`controller.settings.ZenohSettings`): role "service" (router,
    listens) or "client" (connects)."""
    remote = None
    if zenoh.remote_access:
        remote = RemoteAccess(
            root_ca_certificate=zenoh.tls_root_ca_certificate,
            listen_certificate=zenoh.tls_listen_certificate,
            listen_private_key=zenoh.tls_listen_private_key,
            dictionary_file=zenoh.auth_dictionary_file,
            user=zenoh.auth_user,
            password=_read_password(zenoh.auth_password_file))
    if role == "service":
        return SessionSettings(mode="router", listen=tuple(listen if listen is not None else zenoh.listen),
                               remote=remote)
    if role == "client":
        return SessionSettings(mode="client", connect=tuple(connect if connect is not None else zenoh.connect),
                               remote=remote)
    raise ValueError(f"unknown session role {role!r}")


def _read_password(path: str) -> str:
    if not path:
        return ""
    try:
        with open(path, encoding="utf-8") as f:
            return f.read().strip()
    except OSError as e:
        raise ValueError(f"zenoh auth_password_file {path}: cannot read: {e.strerror}") from None


def raise_transmit_priority(priority: int, stop: threading.Event) -> None:
    """SCHED_FIFO for zenoh's transmit thread(s) of this process, once zenoh has started them.

    Every state reaches its subscribers through two threads that must wake: zenoh's transmit thread here and the
    subscriber's receive thread; at normal priority on a busy machine each waits up to a scheduler tick now and then
    (docs/benchmarks.md, "Controller service"). zenoh starts its transmit runtime ("tx-N" threads) with the first client link,
    hence the polling (every second, until `stop` is set). The thread only writes batches to sockets; the loop keeps
    the higher priority."""
    raised: set[int] = set()
    while not stop.wait(1.0):
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            return  # not Linux
        for tid in tids:
            if tid in raised:
                continue
            try:
                with open(f"/proc/self/task/{tid}/comm", encoding="ascii") as f:
                    name = f.read().strip()
                if re.fullmatch(r"tx-\d+", name):
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                    raised.add(tid)
                    log.info("zenoh transmit thread %s: SCHED_FIFO priority %d", name, priority)
            except (ProcessLookupError, FileNotFoundError):
                continue  # the thread ended between the listing and now
            except (OSError, AttributeError) as e:
                log.warning("zenoh transmit thread: no real-time priority (%s)", e)
                return
        if raised:
            return  # zenoh's transmit runtime has a fixed number of threads, started together


def ask_service(session, key: str, payload: bytes, timeout_s: float) -> dict:
    """Query one of the service's queryables and return its parsed reply (`ok`, and `error` or the fields);
    WmraError when none answers within `timeout_s`."""
    from controller.api import messages as msg
    from controller.errors import WmraError

    for reply in session.get(key, payload=payload, timeout=timeout_s):
        if reply.ok is not None:
            return msg.parse_reply(reply.ok.payload.to_bytes(), key)
    raise WmraError(f"no answer from {key} within {timeout_s:g} s (is `wmra serve` running?)")
