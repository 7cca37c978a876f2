"""The emulator in a child process, driven over JSON lines on its stdin/stdout.

The child is ``python -m driver.emulator_process --control --config JSON``:
a :class:`~driver.emulator.PtyEmulator` serving its pty and, in the same
loop, control calls from the parent. Tests use it so that the emulator's
timing does not share a GIL with the driver under test.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import select
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from driver.emulator import EmulatorConfig, EmulatorControl, PtyEmulator
from driver.gravity_world import GravityConfig
from driver.servo_model import MotionModel
from driver.table_world import TableWorld

__all__ = ["EmulatorProcess", "config_from_json", "config_to_json"]

log = logging.getLogger(__name__)


class _JsonLines:
    """One JSON object per line: reads from a file descriptor, writes to a stream."""

    def __init__(self, fd_in: int, stream_out: Any) -> None:
        self._fd = fd_in
        self._out = stream_out
        self._buffer = b""

    def fileno(self) -> int:
        return self._fd

    def receive(self) -> list[dict[str, Any]] | None:
        """Whole messages read so far (None at end of file)."""
        data = os.read(self._fd, 65536)
        if not data:
            return None
        self._buffer += data
        *lines, self._buffer = self._buffer.split(b"\n")
        return [json.loads(line) for line in lines if line.strip()]

    def send(self, message: dict[str, Any]) -> None:
        self._out.write(json.dumps(message).encode() + b"\n")
        self._out.flush()


def config_to_json(config: EmulatorConfig) -> str:
    """The config as JSON (for the child process's command line)."""
    return json.dumps(
        {
            "positions": {str(k): int(v) for k, v in config.positions.items()},
            "link": config.link,
            "baud_rate": config.baud_rate,
            "wire_time": config.wire_time,
            "baud_code": config.baud_code,
            "motion": dataclasses.asdict(config.motion),
            "adapter_latency_s": config.adapter_latency_s,
            "world": None if config.world is None else config.world.to_json(),
            "gravity": None if config.gravity is None else config.gravity.to_json(),
        }
    )


def config_from_json(text: str) -> EmulatorConfig:
    """Inverse of :func:`config_to_json`."""
    data = json.loads(text)
    return EmulatorConfig(
        positions={int(k): int(v) for k, v in data["positions"].items()},
        link=data["link"],
        baud_rate=int(data["baud_rate"]),
        wire_time=bool(data["wire_time"]),
        baud_code=int(data["baud_code"]),
        motion=MotionModel(**data["motion"]),
        adapter_latency_s=float(data["adapter_latency_s"]),
        world=None if data.get("world") is None else TableWorld.from_json(data["world"]),
        gravity=(None if data.get("gravity") is None
                 else GravityConfig.from_json(data["gravity"])),
    )


class EmulatorProcess(EmulatorControl):
    """A :class:`PtyEmulator` in a child Python process.

    The child is ``python -m driver.emulator_process --control``; control calls go
    over its stdin/stdout as JSON lines, its log goes to stderr.

    Args:
        config: What to emulate.
        start_timeout_s: Time allowed for the child to open its pty.
        call_timeout_s: Time allowed for one control call.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        start_timeout_s: float = 20.0,
        call_timeout_s: float = 10.0,
    ) -> None:
        self.config = config or EmulatorConfig()
        self._call_timeout_s = call_timeout_s
        self._lock = threading.Lock()
        package_root = str(Path(__file__).resolve().parent.parent)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            p for p in (package_root, env.get("PYTHONPATH", "")) if p
        )
        self._process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "driver.emulator_process",
                "--control",
                "--config",
                config_to_json(self.config),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            env=env,
        )
        ready = self._read_line(start_timeout_s)
        if ready is None or "ready" not in ready:
            self._process.kill()
            self._process.wait(timeout=5.0)
            raise TimeoutError("the emulator process did not start")
        self.path, self.pts_path = ready["ready"], ready["pts"]

    @property
    def pid(self) -> int:
        return self._process.pid

    def _read_line(self, timeout_s: float) -> dict[str, Any] | None:
        stdout = self._process.stdout
        if stdout is None:  # Popen was given stdout=PIPE: never
            raise RuntimeError("the emulator process has no stdout")
        ready, _, _ = select.select([stdout], [], [], timeout_s)
        if not ready:
            return None
        line = stdout.readline()
        return json.loads(line) if line else None

    def _call(self, name: str, *args: Any) -> Any:
        stdin = self._process.stdin
        if stdin is None:  # Popen was given stdin=PIPE: never
            raise RuntimeError("the emulator process has no stdin")
        with self._lock:
            stdin.write(json.dumps({"call": name, "args": list(args)}).encode() + b"\n")
            stdin.flush()
            reply = self._read_line(self._call_timeout_s)
        if reply is None:
            raise TimeoutError(f"emulator did not answer {name}")
        if "error" in reply:
            raise RuntimeError(f"emulator {name}: {reply['error']}")
        if name == "reappear":
            self.pts_path = reply["ok"]
        return reply["ok"]

    def stop(self) -> None:
        """Stop the child (idempotent)."""
        if self._process.poll() is None:
            with contextlib.suppress(OSError, TimeoutError, ValueError, RuntimeError):
                self._call("stop")
            try:
                self._process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait(timeout=5.0)
        for stream in (self._process.stdin, self._process.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _child_main(argv: list[str]) -> int:
    """``python -m driver.emulator_process --control --config JSON`` (for EmulatorProcess)."""
    if argv[:2] != ["--control", "--config"] or len(argv) != 3:
        sys.stderr.write("usage: python -m driver.emulator_process --control --config JSON\n")
        return 2
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    emulator = PtyEmulator(config_from_json(argv[2]))
    control = _JsonLines(sys.stdin.fileno(), sys.stdout.buffer)
    control.send({"ready": emulator.path, "pts": emulator.pts_path})
    try:
        emulator.run(control)
    finally:
        emulator.stop()
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
