"""End-to-end fixtures: real OS processes (emulator + driver, planner) on
private Unix sockets (or, for the access-controlled setup, TCP loopback
with credentials, as docs/ops.md), and a plain Zenoh client that knows only
the documented JSON.

Nothing here imports armplan: the processes are started as a user would
start them, and the client speaks the protocol of docs/protocol.md.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from tests.zenoh_client import client_session, free_port, query  # noqa: F401 (re-exported)

PREFIX = "armplan/mx28_arm"
REPO = Path(__file__).resolve().parents[2]


def alive(session: zenoh.Session) -> set[str]:
    return {str(r.ok.key_expr) for r in session.liveliness().get(f"{PREFIX}/alive/**",
                                                                   timeout=2.0)
            if r.ok is not None}


@dataclass
class Stack:
    planner_ep: str
    driver_ep: str
    workdir: Path
    sockets: Path | None = None
    """The 0700 directory of its Unix sockets (removed with the stack)."""
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)
    killed: set[str] = field(default_factory=set)
    """Processes a test killed on purpose (their exit is no failure)."""

    def spawn(self, name: str, *args: str) -> subprocess.Popen:
        log = (self.workdir / f"{name}.log").open("ab")
        process = subprocess.Popen(
            [sys.executable, "-m", "transport.cli", *args], cwd=self.workdir,
            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(REPO)},
        )
        self.processes[name] = process
        self.killed.discard(name)
        return process

    def log(self, name: str) -> str:
        return (self.workdir / f"{name}.log").read_text(errors="replace")

    def kill(self, name: str) -> None:
        process = self.processes[name]
        self.killed.add(name)
        if process.poll() is None:
            process.send_signal(signal.SIGKILL)
            process.wait(10)

    def stop_all(self) -> None:
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in self.processes.values():
            try:
                process.wait(15)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5)
        if self.sockets is not None:
            shutil.rmtree(self.sockets, ignore_errors=True)


def wait_for(predicate, timeout_s: float, what: str, stack: Stack | None = None):  # type: ignore[no-untyped-def]
    """Poll ``predicate`` until it is truthy; fail at once if a stack process died."""
    deadline = time.monotonic() + timeout_s
    failure = f"timed out waiting for {what}"
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        dead = {n: p.returncode for n, p in (stack.processes if stack else {}).items()
                if n not in stack.killed and p.poll() is not None}
        if dead:
            failure = f"{what}: processes exited {dead}"
            break
        time.sleep(0.2)
    logs = ""
    if stack is not None:
        logs = "\n".join(f"--- {n}\n{stack.log(n)[-2000:]}" for n in stack.processes)
    raise AssertionError(f"{failure}\n{logs}")


def socket_dir() -> Path:
    """A directory of mode 0700 with a short path (a Unix socket's path
    has at most 107 bytes; pytest's tmp_path can be longer)."""
    return Path(tempfile.mkdtemp(prefix="ap-"))


def unix(directory: Path, name: str) -> str:
    return f"unixsock-stream/{directory / name}.sock"


def start_stack(workdir: Path, zenoh_configs: dict[str, str] | None = None,
                sockets: Path | None = None, world_file: Path | None = None) -> Stack:
    """The driver (on the emulator) and the planner. Without configs both
    are on private Unix sockets; with the access-controlled configs of
    :func:`copy_deploy_configs` (written for ``sockets``) the driver
    listens on its Unix socket for the planner and on TCP for clients, and
    the planner on TCP, as docs/ops.md sets them up."""
    sockets = sockets or socket_dir()
    configs = zenoh_configs or {}
    # No timing flags: the driver's --sim defaults must hold on a loaded machine.
    driver_args = ["driver", "--sim"]
    planner_args = ["serve", "--world-file", str(world_file or workdir / "world.json")]
    if configs:
        stack = Stack(f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}", workdir,
                      sockets)
        driver_args += ["--zenoh-config", configs["driver"], "--listen", unix(sockets, "driver"),
                        "--listen", stack.driver_ep]
        planner_args += ["--zenoh-config", configs["planner"], "--listen", stack.planner_ep]
    else:
        stack = Stack(unix(sockets, "planner"), unix(sockets, "driver"), workdir, sockets)
        # The driver only listens; the planner connects to it.
        driver_args += ["--listen", stack.driver_ep]
        planner_args += ["--listen", stack.planner_ep, "--connect", stack.driver_ep]
    stack.spawn("driver", *driver_args)
    stack.spawn("planner", *planner_args)
    return stack


def wait_linked(stack: Stack, user: str | None = None, password: str | None = None) -> None:
    """Wait until the planner sees the driver: a session on the planner's
    endpoint alone sees both tokens only through the planner's link."""
    sessions: list[zenoh.Session] = []

    def linked() -> bool:
        if not sessions:  # a client session opens only once the planner listens
            try:
                sessions.append(client_session([stack.planner_ep], user, password, pinned=True))
            except zenoh.ZError:
                return False
        return {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"} <= alive(sessions[0])

    try:
        wait_for(linked, 90.0, "the planner linked to the driver", stack)
    finally:
        for session in sessions:
            session.close()


@contextlib.contextmanager
def live_stack(workdir: Path, world_file: Path | None = None
               ) -> Iterator[tuple[Stack, zenoh.Session]]:
    """A started stack and a plain client of both processes, once both are
    alive; everything stopped afterwards."""
    running = start_stack(workdir, world_file=world_file)
    client = client_session([running.planner_ep, running.driver_ep])
    try:
        wait_linked(running)
        # The client opened before the sockets listened: its own links come
        # up on Zenoh's retries, and a query before them finds no queryable
        # and returns no reply at once (seen on a loaded machine).
        wait_for(lambda: {f"{PREFIX}/alive/planner", f"{PREFIX}/alive/driver"} <= alive(client),
                 90.0, "the client linked to both", running)
        yield running, client
    finally:
        client.close()
        running.stop_all()


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[Stack]:
    with live_stack(tmp_path_factory.mktemp("stack")) as (running, client):
        running.client = client  # type: ignore[attr-defined]
        yield running


def copy_deploy_configs(workdir: Path, sockets: Path) -> dict[str, Path]:
    """The access-controlled setup as docs/ops.md makes it: `armplan
    credentials DIR` (random passwords), its runtime directory ``sockets``."""
    result = subprocess.run([sys.executable, "-m", "transport.cli", "credentials", str(workdir),
                             "--runtime-dir", str(sockets)],
                            capture_output=True, text=True, timeout=60, check=False, cwd=REPO)
    assert result.returncode == 0, result.stderr
    return {"driver": workdir / "driver.json5", "planner": workdir / "planner.json5"}


def wait_driver_idle(session: zenoh.Session, timeout_s: float = 60.0) -> dict:
    """The driver's state once it reports idle (a bus fault recovers by itself)."""
    box: list[dict] = []
    subscriber = session.declare_subscriber(
        f"{PREFIX}/state", lambda s: box.append(json.loads(s.payload.to_bytes())))
    try:
        return wait_for(lambda: box and box[-1]["status"] == "idle" and box[-1], timeout_s,
                        "the driver to be idle")
    finally:
        subscriber.undeclare()
