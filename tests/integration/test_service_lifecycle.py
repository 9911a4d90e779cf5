"""The service's processes ending on their own: a telemetry process that dies (killed, or failing) is reported in
one line, not a traceback, and the service runs on."""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import time

import pytest

from controller.service import ControllerService
from drivers.registry import create_driver

pytest.importorskip("drivers.sim.driver", reason="the simulated arm (drivers/sim) is needed")
from test_service import Client, free_port, planner, service_config  # noqa: E402,F401  (planner: a fixture)

def _wait_for(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


# ----- telemetry dying later --------------------------------------------------------------------------------

def _telemetry_errors(caplog) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.name == "wmra.telemetry" and r.levelno >= logging.ERROR]


def test_a_telemetry_process_killed_later_is_reported_in_one_line_and_the_service_runs_on(tmp_path, planner,
                                                                                           caplog):
    caplog.set_level(logging.INFO, logger="wmra")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    service = ControllerService(service_config(tmp_path), create_driver("sim"), listen=[endpoint], planner=planner,
                                telemetry=True, rrd=str(tmp_path / "t.rrd"))
    service.start()
    client = Client(endpoint)
    try:
        client.wait_for(lambda s: s.mode == "idle", 10.0)
        telemetry = [p for p in multiprocessing.active_children() if p.name == "wmra-telemetry"]
        assert len(telemetry) == 1
        os.kill(telemetry[0].pid, signal.SIGKILL)
        assert _wait_for(lambda: _telemetry_errors(caplog), 10.0), "the telemetry process's end was not reported"
        t_reported = time.time()
        time.sleep(0.3)
        assert client.states_since(t_reported) and client.state.mode == "idle"  # the service runs on
    finally:
        client.close()
        service.close()
    errors = _telemetry_errors(caplog)
    assert len(errors) == 1 and errors[0].exc_info is None
    line = errors[0].getMessage()
    assert "\n" not in line and "telemetry process ended" in line and f"exit code {-signal.SIGKILL}" in line, line


def test_a_failing_telemetry_process_reports_its_error_in_one_line_not_a_traceback(tmp_path, caplog, capfd):
    from controller.telemetry import TelemetryProcess

    caplog.set_level(logging.INFO, logger="wmra")
    (tmp_path / "rrd").mkdir()  # what the start-up check refuses, given to the process itself
    telemetry = TelemetryProcess(f"tcp/127.0.0.1:{free_port()}", "jaco", str(tmp_path / "rrd"), "")
    telemetry.start()
    try:
        assert _wait_for(lambda: _telemetry_errors(caplog), 120.0), "the telemetry process's end was not reported"
    finally:
        telemetry.close(1.0)
    errors = _telemetry_errors(caplog)
    assert len(errors) == 1 and errors[0].exc_info is None
    line = errors[0].getMessage()
    assert "\n" not in line and "exit code 1" in line and "goes on without telemetry" in line, line
    assert "Traceback" not in capfd.readouterr().err
