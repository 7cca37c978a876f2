"""Zenoh fixtures: real sessions on loopback, multicast off, free ports."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator

import pytest
import zenoh

from transport.config import SessionSettings, open_session


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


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


def ask(session: zenoh.Session, key: str, body, timeout: float = 30.0) -> list[tuple[str, dict]]:
    """Every reply to a query: ("ok" | "err", decoded JSON)."""
    payload = body if isinstance(body, bytes) else json.dumps(body).encode()
    out = []
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            out.append(("ok", json.loads(reply.ok.payload.to_bytes())))
        else:
            out.append(("err", json.loads(reply.err.payload.to_bytes())))
    return out
