"""``armplan driver`` and ``armplan emulator``: exit codes, one-line errors,
a trajectory file run on the emulator, the emulator as a process."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import dynamixel_sdk
import numpy as np
import pytest

from driver.bus import BusOptions
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from driver.moves import chain
from driver.sdk import set_latency_timer
from driver.state import Status
from scenes.model import Robot
from tests.driver.settings import CLI_COMM_TIMEOUT_S, CLI_LATENCY_MS, TEST_LATENCY_MS, started
from transport.driver_cli import home_positions, main_driver

pytestmark = pytest.mark.timeout(40)

ROOT = Path(__file__).resolve().parents[2]
LATENCY = ["--latency-ms", str(CLI_LATENCY_MS), "--comm-timeout-s", str(CLI_COMM_TIMEOUT_S)]


def _write(path: Path, data: object) -> str:
    path.write_text(json.dumps(data))
    return str(path)


@pytest.fixture
def trajectory_file(robot: Robot, tmp_path: Path) -> str:
    goal = robot.q_home + np.array([0.4, -0.2, 0.3, 0.1, -0.5])
    trajectory = chain(robot, [robot.q_home, goal, robot.q_home], gripper={1: "close"})
    return _write(tmp_path / "traj.json", {**trajectory.to_json(), "limits_used": {}})


def test_run_a_trajectory_file_on_the_emulator(trajectory_file: str, capsys) -> None:
    assert main_driver(["--sim", *LATENCY, "--run", trajectory_file]) == 0
    out, err = capsys.readouterr()
    # under gravity the goal leads by the sag, which is not a whole tick: the
    # arm ends within one tick of the plan
    assert "trajectory 1 done" in out and re.search(r"final gap [01] ticks", out), out
    assert err == ""


def test_the_armplan_command_dispatches_here(trajectory_file: str, capsys) -> None:
    from transport.cli import main

    assert main(["driver", "--sim", *LATENCY, "--run", trajectory_file]) == 0
    assert "trajectory 1 done" in capsys.readouterr().out


def test_a_planner_reply_holding_the_trajectory_is_accepted(
    trajectory_file: str, tmp_path: Path, capsys
) -> None:
    reply = {"version": 1, "trajectory": json.loads(Path(trajectory_file).read_text())}
    assert main_driver(["--sim", *LATENCY, "--run", _write(tmp_path / "reply.json", reply)]) == 0
    assert "done" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "status", "message"),
    [
        (["--sim", "--port", "/dev/ttyUSB0"], 2, "not allowed with"),
        ([], 2, "one of the arguments --port --sim is required"),
        (["--sim", "--rate", "0"], 2, "--rate"),
        (["--sim", "--run", "/nonexistent/traj.json"], 2, "cannot read"),
        (["--sim", "--robot", "/nonexistent/robot.toml"], 2, "no such file"),
        (["--port", "/nonexistent/ttyUSB9", "--run", "-"], 2, "cannot read"),
    ],
)
def test_errors_are_one_line_and_a_status(
    argv: list[str], status: int, message: str, capsys
) -> None:
    assert main_driver(argv) == status
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("armplan driver: error: ")
    assert message in lines[0]
    assert "Traceback" not in err and out == ""


def test_a_missing_port_fails_with_status_1(trajectory_file: str, capsys) -> None:
    assert main_driver(["--port", "/nonexistent/ttyUSB9", "--run", trajectory_file]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "/nonexistent/ttyUSB9" in err


def test_a_rejected_trajectory_names_the_problem(robot: Robot, tmp_path: Path, capsys) -> None:
    start = robot.q_home + np.array([0, 0, 0.3, 0, 0])  # not where the arm is
    trajectory = chain(robot, [start, robot.q_home])
    assert (
        main_driver(["--sim", *LATENCY, "--run", _write(tmp_path / "t.json", trajectory.to_json())])
        == 2
    )
    err = capsys.readouterr().err
    assert err.startswith("armplan driver: error: elbow starts at") and err.count("\n") == 1


def test_a_malformed_file_is_refused(tmp_path: Path, capsys) -> None:
    (tmp_path / "bad.json").write_text("{not json")
    assert main_driver(["--sim", "--run", str(tmp_path / "bad.json")]) == 2
    assert "is not JSON" in capsys.readouterr().err
    assert main_driver(["--sim", "--run", _write(tmp_path / "t.json", {"t": [0, 1]})]) == 2
    assert "joint_names" in capsys.readouterr().err


def _python(code: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
    )


def test_emulator_process_prints_its_pty_and_stops_on_sigterm(tmp_path: Path) -> None:
    link = tmp_path / "ttyEMU"
    process = _python(
        "import sys; from transport.driver_cli import main_emulator; "
        f"sys.exit(main_emulator(['--link', {str(link)!r}]))"
    )
    try:
        path = process.stdout.readline().strip()
        assert path == str(link) and os.path.realpath(link).startswith("/dev/pts/")
        set_latency_timer(TEST_LATENCY_MS)
        port = dynamixel_sdk.PortHandler(path)
        assert port.openPort()
        assert dynamixel_sdk.PacketHandler(1.0).ping(port, 6) == (29, 0, 0)
        port.closePort()
        process.send_signal(signal.SIGTERM)
        assert process.wait(10) == 0
        assert not link.exists()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(5)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def test_driver_serves_until_sigint() -> None:
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    process = _python(
        "import sys; from transport.driver_cli import main_driver; "
        f"sys.exit(main_driver(['--sim', '--listen', {endpoint!r}]))"
    )
    try:
        line = process.stdout.readline()
        assert "armplan/mx28_arm/command/execute ready on /dev/pts/" in line
        process.send_signal(signal.SIGINT)
        assert process.wait(15) == 0
        # Nothing on stderr but the one start-up line: TCP loopback is open
        # to every local account.
        lines = process.stderr.read().splitlines()
        assert len(lines) == 1, lines
        assert lines[0].startswith(f"armplan driver: listening on {endpoint}: any local "
                                   "account can connect")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(5)


def test_a_torque_off_fault_waits_for_armplan_driver_reset(robot: Robot, capsys) -> None:
    """Over a real Zenoh session: an overload keeps the servo unpowered until
    ``armplan driver reset``; a reset while the overload stands says so."""
    from driver.executor import Executor, ExecutorOptions
    from transport.config import SessionSettings, open_session
    from transport.driver_cli import main_reset
    from transport.driver_node import DriverNode

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    emulator = EmulatorProcess(EmulatorConfig(positions=home_positions(robot)))
    executor = Executor(robot, emulator.path, ExecutorOptions(
        bus=BusOptions(latency_timer_ms=CLI_LATENCY_MS), comm_timeout_s=CLI_COMM_TIMEOUT_S))
    session = open_session(SessionSettings(listen=[endpoint]))
    node = None
    try:
        assert started(executor).status is Status.IDLE
        node = DriverNode(executor, session).start()
        emulator.set_overload(2)
        state = executor.wait_for(lambda s: s.status is Status.FAULT, 10.0)
        assert state.fault is not None and state.fault.needs_reset
        assert main_reset(["--connect", endpoint]) == 1  # the overload stands
        assert "still fault" in capsys.readouterr().err
        emulator.clear_faults()
        time.sleep(0.5)
        assert executor.state().status is Status.FAULT  # nothing clears it but a person
        assert emulator.registers(2)["torque_enable"] == 0
        assert main_reset(["--connect", endpoint]) == 0
        assert json.loads(capsys.readouterr().out)["status"] == "idle"
        assert emulator.registers(2)["torque_enable"] == 1
        assert node.counters["reset"] == 2
    finally:
        if node is not None:
            node.close()
        session.close()
        executor.close()
        emulator.stop()


def test_a_reset_with_no_driver_says_so(capsys) -> None:
    from transport.driver_cli import main_reset

    assert main_reset(["--connect", f"tcp/127.0.0.1:{_free_port()}", "--timeout-s", "1"]) == 2
    assert "no driver answered" in capsys.readouterr().err
