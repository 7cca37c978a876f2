"""Zenoh fixtures: real sessions on loopback, multicast off, free ports."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import zenoh

from tests.zenoh_client import free_port
from transport.config import SessionSettings, open_session


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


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
