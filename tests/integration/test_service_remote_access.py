"""Remote access, the documented opt-in: the real service listening on zenoh TLS with user/password
authentication (certificates made here with openssl, on the loopback interface). An authorised client commands
the arm; a client with a wrong password, or without TLS, cannot even connect."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
import time

import numpy as np
import pytest

from controller.api import messages as msg
from controller.api.keys import ArmKeys
from controller.api.session import SessionSettings, config_dict, open_session, settings_from_config
from controller.service import ControllerService
from drivers.registry import create_driver

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from test_service import free_port, planner, service_config  # noqa: E402,F401  (planner: a fixture)

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make certificates")


def make_certificates(d):
    def run(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)
    run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / "ca.key"), "-out", str(d / "ca.pem"),
        "-days", "2", "-subj", "/CN=wmra test CA")
    run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(d / "key.pem"), "-out", str(d / "service.csr"),
        "-subj", "/CN=localhost")
    (d / "ext").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    run("x509", "-req", "-in", str(d / "service.csr"), "-CA", str(d / "ca.pem"), "-CAkey", str(d / "ca.key"),
        "-CAcreateserial", "-out", str(d / "cert.pem"), "-days", "2", "-extfile", str(d / "ext"))


def test_only_authenticated_clients_reach_the_service(tmp_path, planner):
    make_certificates(tmp_path)
    (tmp_path / "users.txt").write_text("alice:correct horse\n")
    (tmp_path / "alice.pw").write_text("correct horse\n")
    (tmp_path / "mallory.pw").write_text("guess\n")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = service_config(tmp_path, **{"zenoh.remote_access": True,
                                         "zenoh.tls_listen_certificate": str(tmp_path / "cert.pem"),
                                         "zenoh.tls_listen_private_key": str(tmp_path / "key.pem"),
                                         "zenoh.auth_dictionary_file": str(tmp_path / "users.txt")})
    service = ControllerService(config, create_driver("sim"), listen=[endpoint], planner=planner)
    service.start()
    try:
        # the loop connects the driver on its own thread: wait for it, as the other service tests do
        deadline = time.monotonic() + 10.0
        while service.loop.mode.value != "idle" and time.monotonic() < deadline:
            time.sleep(0.02)

        def client_settings(user, password_file):
            z = dataclasses.replace(config.settings.zenoh, tls_root_ca_certificate=str(tmp_path / "ca.pem"),
                                    auth_user=user, auth_password_file=str(password_file))
            return settings_from_config(z, "client", connect=[endpoint])

        alice = open_session(client_settings("alice", tmp_path / "alice.pw"))
        try:
            replies = list(alice.get(ArmKeys().srv("status"), timeout=5.0))
            assert msg.parse_reply(replies[0].ok.payload.to_bytes())["mode"] == "idle"
            end = time.monotonic() + 0.6
            while time.monotonic() < end:
                cmd = msg.JoystickCommand(np.array([0.0, 0.0, 0.04]), np.zeros(3), 0.0, time.time(), None)
                alice.put(ArmKeys().joystick, cmd.encode())
                time.sleep(0.02)
            assert service.loop.mode.value == "teaching"  # the authorised client commands the arm
        finally:
            alice.close()
        with pytest.raises(Exception, match="Unable to connect"):
            open_session(client_settings("mallory", tmp_path / "mallory.pw"))
        # a plain, unencrypted connection to another host than 127.0.0.1 (here a name, which may resolve to
        # anything) is refused by the configuration itself; only the configuration is built, nothing connects
        with pytest.raises(ValueError, match="not allowed"):
            config_dict(SessionSettings(mode="client", connect=(f"tcp/localhost:{endpoint.rsplit(':', 1)[1]}",)))
        received = service.counters.received.get("cmd/joystick", 0)
        assert received > 10
    finally:
        service.close()
