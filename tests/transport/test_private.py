"""--private: a Unix socket only the owner's processes reach, checked from
another uid (``nobody``) on real Zenoh sessions."""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from scenes.exceptions import ConfigError, InvalidInput
from transport.config import (
    SessionSettings,
    endpoints,
    open_session,
    open_to_local_accounts,
    private_dir,
    private_endpoint,
)

SYSTEM_PYTHON = "/usr/bin/python3"
NOBODY = 65534
CONNECT = ("import socket, sys\n"
           "s = socket.socket(socket.AF_UNIX)\n"
           "try:\n"
           "    s.connect(sys.argv[1])\n"
           "except PermissionError:\n"
           "    sys.exit(3)\n")


def _as_nobody(path: str) -> int:
    """Exit status of a plain socket connect to ``path`` run as uid nobody:
    0 connected, 3 permission denied."""
    done = subprocess.run(
        ["setpriv", f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups",
         SYSTEM_PYTHON, "-c", CONNECT, path], capture_output=True, text=True, timeout=30)
    return done.returncode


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
def test_another_account_cannot_reach_the_private_socket(runtime):
    endpoint = private_endpoint("planner")
    socket_path = endpoint.removeprefix("unixsock-stream/")
    server = open_session(SessionSettings(listen=[endpoint]))
    try:
        queryable = server.declare_queryable("armplan/test/ping",
                                             lambda query: query.reply(query.key_expr, b"pong"))
        client = open_session(SessionSettings(connect=[endpoint]))
        try:
            replies = []
            for _ in range(50):  # the owner's client: connected once the link is up
                replies = [r for r in client.get("armplan/test/ping", timeout=2.0) if r.ok]
                if replies:
                    break
                time.sleep(0.05)
            assert [r.ok.payload.to_bytes() for r in replies] == [b"pong"]
        finally:
            client.close()
        os.chmod(socket_path, 0o777)  # even a socket anyone may write to
        directory = Path(socket_path).parent
        assert directory.stat().st_mode & 0o777 == 0o700
        assert _as_nobody(socket_path) == 3  # stopped by the directory
        directory.chmod(0o755)  # the control: without it, nobody gets in
        try:
            assert _as_nobody(socket_path) == 0
        finally:
            directory.chmod(0o700)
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
    assert endpoints([], None, False, "tcp/127.0.0.1:7447", "planner") == ["tcp/127.0.0.1:7447"]
    assert endpoints(["tcp/127.0.0.1:9"], None, False, "x", "planner") == ["tcp/127.0.0.1:9"]
    assert endpoints([], "zenoh.json5", False, "x", "planner") == []
    private = endpoints([], None, True, "x", "planner")
    assert private == [f"unixsock-stream/{runtime / 'armplan' / 'planner.sock'}"]
    with pytest.raises(InvalidInput):
        endpoints(["tcp/127.0.0.1:9"], None, True, "x", "planner")
    assert open_to_local_accounts(SessionSettings(listen=["tcp/127.0.0.1:7447"])) == [
        "tcp/127.0.0.1:7447"]
    assert open_to_local_accounts(SessionSettings(listen=private)) == []
    assert open_to_local_accounts(SessionSettings(listen=["tcp/127.0.0.1:7447"],
                                                  config_file="acl.json5")) == []
