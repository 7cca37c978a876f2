"""--private: a Unix socket only the owner's processes reach, checked from
another uid (``nobody``) on real Zenoh sessions; and the TCP + access-control
setup, from that uid, without and with credentials."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from scenes.exceptions import ConfigError
from transport.config import (
    SessionSettings,
    endpoints,
    open_session,
    open_to_local_accounts,
    private_dir,
    private_endpoint,
)
from transport.credentials import write_credentials

SYSTEM_PYTHON = "/usr/bin/python3"
NOBODY = 65534
CLIENT = """
import json, sys, time
import zenoh

results = []
for case in json.load(sys.stdin):
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps([case["endpoint"]]))
    if case["user"] is not None:
        config.insert_json5("transport/auth/usrpwd",
                            json.dumps({"user": case["user"], "password": case["password"]}))
    try:
        session = zenoh.open(config)
    except Exception:  # nothing reached
        results.append([])
        continue
    replies, deadline = [], time.monotonic() + case["wait_s"]
    while not replies and time.monotonic() < deadline:
        replies = [r.ok.payload.to_bytes().decode()
                   for r in session.get(case["key"], timeout=1.0) if r.ok is not None]
        if not replies:
            time.sleep(0.1)
    session.close()
    results.append(replies)
print(json.dumps(results))
"""
REACHED_S = 30.0
"""How long a client that should get through keeps trying (it stops at the
first reply): the link and, with access control, the handshake come up
while it asks."""
REFUSED_S = 3.0
"""How long a client that should get nowhere keeps asking."""


@dataclass(frozen=True)
class Ask:
    """One Zenoh query from another account: where, as whom, for what."""

    endpoint: str
    key: str
    user: str | None = None
    password: str | None = None
    reached: bool = False
    """Whether it should get through (it then waits up to REACHED_S)."""


@pytest.fixture(scope="module")
def zenoh_for_others() -> Iterator[Path]:
    """This environment's zenoh package, copied where another account can
    read it (the test's own environment lives under a private home)."""
    base = Path(tempfile.mkdtemp(prefix="armplan-zenoh-", dir="/tmp"))
    shutil.copytree(Path(zenoh.__file__).parent, base / "zenoh")
    for path in [base, *base.rglob("*")]:
        path.chmod(0o755 if path.is_dir() else 0o644)
    yield base
    shutil.rmtree(base, ignore_errors=True)


def _ask_as_nobody(site: Path, asks: list[Ask]) -> list[list[str]]:
    """The replies each of ``asks`` gets from a real Zenoh client session of
    uid nobody (the system python and a readable copy of zenoh)."""
    cases = [{"endpoint": a.endpoint, "key": a.key, "user": a.user, "password": a.password,
              "wait_s": REACHED_S if a.reached else REFUSED_S} for a in asks]
    done = subprocess.run(
        ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups",
         "env", f"PYTHONPATH={site}", "HOME=/", SYSTEM_PYTHON, "-c", CLIENT],
        input=json.dumps(cases), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _owner_asks(endpoint: str, key: str, extra: dict | None = None) -> list[str]:
    """The replies the owner's own client gets (this process's uid)."""
    client = open_session(SessionSettings(connect=[endpoint], extra=extra or {}))
    try:
        deadline = time.monotonic() + REACHED_S
        while time.monotonic() < deadline:
            replies = [r.ok.payload.to_bytes().decode()
                       for r in client.get(key, timeout=1.0) if r.ok is not None]
            if replies:
                return replies
            time.sleep(0.05)
        return []
    finally:
        client.close()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


needs_root = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("setpriv") is None or not Path(SYSTEM_PYTHON).exists(),
    reason="switching to another uid needs root, setpriv and the system python (CI has them)")


@pytest.fixture
def runtime(monkeypatch):
    # A runtime directory others may enter (0755): only armplan's own 0700
    # directory inside stands between them and the socket.
    base = Path(tempfile.mkdtemp(prefix="armplan-runtime-", dir="/tmp"))
    base.chmod(0o755)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(base))
    yield base
    shutil.rmtree(base, ignore_errors=True)


@needs_root
def test_another_account_cannot_reach_the_private_socket(runtime, zenoh_for_others):
    endpoint = private_endpoint("planner")
    socket_path = Path(endpoint.removeprefix("unixsock-stream/"))
    key = "armplan/test/ping"
    server = open_session(SessionSettings(listen=[endpoint]))
    try:
        queryable = server.declare_queryable(key, lambda query: query.reply(key, b"pong"))
        assert _owner_asks(endpoint, key) == ["pong"]
        socket_path.chmod(0o777)  # even a socket anyone may write to
        assert socket_path.parent.stat().st_mode & 0o777 == 0o700
        asks = [Ask(endpoint, key)]
        assert _ask_as_nobody(zenoh_for_others, asks) == [[]]  # stopped by the directory
        socket_path.parent.chmod(0o755)  # the control: without it, nobody gets in
        try:
            assert _ask_as_nobody(zenoh_for_others, [Ask(endpoint, key, reached=True)]) == [
                ["pong"]]
        finally:
            socket_path.parent.chmod(0o700)
        queryable.undeclare()
    finally:
        server.close()


@needs_root
def test_another_account_reaches_nothing_without_credentials_on_tcp_acl(
        tmp_path, zenoh_for_others):
    """The TCP + access-control setup (docs/ops.md), as `armplan credentials`
    writes it: the driver's config, on a free loopback port."""
    written = write_credentials(tmp_path / "zenoh")
    passwords = dict(line.split(":", 1)
                     for line in written["credentials.txt"].read_text().split())
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    key = "armplan/test/command/execute"
    server = open_session(SessionSettings(
        listen=[endpoint], config_file=str(written["driver.json5"]),
        extra={"transport/auth/usrpwd/dictionary_file": str(written["credentials.txt"])}))
    try:
        queryable = server.declare_queryable(key, lambda query: query.reply(key, b"moved"))
        planner = {"transport/auth/usrpwd": {"user": "planner",
                                             "password": passwords["planner"]}}
        assert _owner_asks(endpoint, key, planner) == ["moved"]
        replies = _ask_as_nobody(zenoh_for_others, [
            Ask(endpoint, key),  # no credentials
            Ask(endpoint, key, "planner", "not-the-password"),
            Ask(endpoint, key, "observer", passwords["observer"]),  # known, not allowed
            Ask(endpoint, key, "planner", passwords["planner"], reached=True),  # the control
        ])
        assert replies == [[], [], [], ["moved"]]
        queryable.undeclare()
    finally:
        server.close()


def test_a_private_directory_someone_else_could_enter_is_refused(runtime):
    directory = runtime / "armplan"
    directory.mkdir(mode=0o755)
    directory.chmod(0o755)
    with pytest.raises(ConfigError, match="0700"):
        private_dir()
    directory.chmod(0o700)
    assert private_dir() == directory


def test_endpoints_and_the_open_warning(runtime):
    private = [f"unixsock-stream/{runtime / 'armplan' / 'planner.sock'}"]
    assert endpoints([], None, "planner") == private  # the default: private
    assert endpoints(["tcp/127.0.0.1:9"], None, "planner") == ["tcp/127.0.0.1:9"]
    assert endpoints([], "zenoh.json5", "planner") == []  # the file says
    assert endpoints([], None, "planner", "driver") == private + [
        f"unixsock-stream/{runtime / 'armplan' / 'driver.sock'}"]
    assert open_to_local_accounts(SessionSettings(listen=["tcp/127.0.0.1:7447"])) == [
        "tcp/127.0.0.1:7447"]
    assert open_to_local_accounts(SessionSettings(listen=private)) == []
    assert open_to_local_accounts(SessionSettings(listen=["tcp/127.0.0.1:7447"],
                                                  config_file="acl.json5")) == []


def _tree(root: int) -> set[int]:
    """``root`` and every process descended from it."""
    children: dict[int, list[int]] = {}
    for line in subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True,
                               text=True, check=True).stdout.splitlines():
        pid, ppid = map(int, line.split())
        children.setdefault(ppid, []).append(pid)
    found, todo = set(), [root]
    while todo:
        pid = todo.pop()
        found.add(pid)
        todo += children.get(pid, [])
    return found


def _tcp_listeners(pids: set[int]) -> list[str]:
    """The TCP listening sockets any of ``pids`` holds (``ss -ltnp``)."""
    lines = subprocess.run(["ss", "-Hltnp"], capture_output=True, text=True,
                           check=True).stdout.splitlines()
    return [line for line in lines
            if any(int(pid) in pids for pid in re.findall(r"pid=(\d+)", line))]


@needs_root
@pytest.mark.skipif(shutil.which("ss") is None, reason="needs ss (iproute2)")
@pytest.mark.timeout(240)
def test_serve_and_driver_with_no_flags_are_private(runtime, zenoh_for_others, tmp_path):
    """`armplan driver --sim` and `armplan serve` as a user starts them, with
    no Zenoh flag: no TCP listener in either process tree, and another
    account's real Zenoh client reaches neither, while the owner's does."""
    env = {**os.environ, "XDG_RUNTIME_DIR": str(runtime), "PYTHONUNBUFFERED": "1"}
    logs = {name: (tmp_path / f"{name}.log").open("wb") for name in ("driver", "planner")}
    processes = {
        "driver": subprocess.Popen([sys.executable, "-m", "transport.cli", "driver", "--sim"],
                                   env=env, stdout=logs["driver"], stderr=subprocess.STDOUT),
        "planner": subprocess.Popen([sys.executable, "-m", "transport.cli", "serve",
                                     "--workers", "1", "--world-file",
                                     str(tmp_path / "world.json")],
                                    env=env, stdout=logs["planner"], stderr=subprocess.STDOUT),
    }
    planner = f"unixsock-stream/{runtime / 'armplan' / 'planner.sock'}"
    driver = f"unixsock-stream/{runtime / 'armplan' / 'driver.sock'}"
    world = "armplan/mx28_arm/world"  # answered to a bare query
    try:
        deadline = time.monotonic() + 180.0
        answered: list[str] = []
        while not answered and time.monotonic() < deadline:
            assert all(p.poll() is None for p in processes.values()), (
                (tmp_path / "planner.log").read_text(), (tmp_path / "driver.log").read_text())
            if (runtime / "armplan" / "planner.sock").exists():
                answered = _owner_asks(planner, world)
        assert answered, (tmp_path / "planner.log").read_text()
        pids = set().union(*(_tree(p.pid) for p in processes.values()))
        assert _tcp_listeners(pids) == []
        assert all("listening on tcp" not in (tmp_path / f"{n}.log").read_text()
                   for n in processes)
        assert _ask_as_nobody(zenoh_for_others, [
            Ask(planner, world), Ask(driver, "armplan/mx28_arm/command/execute"),
            Ask(driver, "armplan/mx28_arm/command/reset")]) == [[], [], []]
    finally:
        for process in processes.values():
            process.send_signal(signal.SIGINT)
        for process in processes.values():
            try:
                process.wait(20)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5)
        for log in logs.values():
            log.close()
