"""The same service on the Kinova protocol driver, talking to the emulated JACO on python-can's virtual bus (the
hardware boundary is the only fake): joystick motion, soft stop, e-stop latch and resume."""

from __future__ import annotations

import time

import numpy as np
import pytest

from controller.service import ControllerService
from drivers.registry import create_driver
from test_service import KEYS, Client, free_port, position, service_config


@pytest.fixture
def running(tmp_path):
    from controller.commands.serve import driver_options
    from controller.config import load_config
    from controller.planning import PlanningProcess
    from controller.trajectory import PlanSettings
    from controller.safety import limits_from_config
    from drivers.jaco.limits import arm_info

    config = service_config(tmp_path)
    options = driver_options(load_config(None), "kinova")
    # A reply deadline as generous as the other emulator tests give: the emulated arm is a thread sharing the
    # cores and the GIL with the whole service (a real arm answers on its own CPU); one reply starved past the
    # 100 ms default faulted the link before the loop's first state, and the service rightly stayed there.
    options.update(transport="emulator", emulator_channel=f"wmra-test-{free_port()}", reply_timeout_s=0.5)
    driver = create_driver("kinova", **options)
    limits = limits_from_config(config.settings.safety, arm_info(command_timeout_s=0.1), 100.0)
    planner = PlanningProcess(PlanSettings.from_config(config), limits)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = ControllerService(config, driver, listen=[endpoint], planner=planner)
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
        yield service, client
    finally:
        client.close()
        service.close()
        planner.close()


def test_joystick_stop_and_estop_on_the_emulated_kinova_arm(running):
    service, client = running
    start = position(client.state)
    client.stream(1.0, linear=(0.0, 0.0, 0.03))
    assert client.state.mode == "teaching"
    assert position(client.state)[2] > start[2] + 0.01  # no mouth point known: at most 0.05 m/s, upwards
    client.session.put(KEYS.stop, b"")
    client.wait_for(lambda s: s.mode == "idle", 3.0)
    rest = position(client.state)
    time.sleep(0.3)
    assert np.linalg.norm(position(client.state) - rest) < 0.002
    client.stream(0.2)
    client.stream(0.5, linear=(0.0, 0.0, -0.03))
    client.session.put(KEYS.estop, b"")
    client.wait_for(lambda s: s.mode == "estopped", 1.0)
    latched = position(client.state)
    client.stream(0.4, linear=(0.0, 0.0, -0.03))
    assert client.state.mode == "estopped" and np.linalg.norm(position(client.state) - latched) < 0.003
    time.sleep(0.3)
    assert client.query("resume")["mode"] == "idle"
    time.sleep(0.3)
    assert np.linalg.norm(position(client.state) - latched) < 0.003  # resuming never moves
    client.stream(0.6, linear=(0.0, 0.0, 0.03))  # and the arm answers the joystick again
    assert client.state.mode == "teaching" and position(client.state)[2] > latched[2] + 0.005
