"""Zenoh fixtures: real sessions on private Unix sockets (a 0700 directory
of the test's own), multicast off."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from transport.config import SessionSettings, open_session


@pytest.fixture
def endpoint() -> Iterator[str]:
    directory = Path(tempfile.mkdtemp(prefix="ap-"))  # short: a socket path has <= 107 bytes
    yield f"unixsock-stream/{directory / 'planner.sock'}"
    shutil.rmtree(directory, ignore_errors=True)


@pytest.fixture
def session_factory() -> Iterator:
    opened: list[zenoh.Session] = []

    def make(listen=(), connect=()) -> zenoh.Session:
        session = open_session(SessionSettings(listen=list(listen), connect=list(connect)))
        opened.append(session)
        return session

    yield make
    for session in reversed(opened):
        session.close()
