"""A plain Zenoh client for tests: loopback, multicast off, JSON replies.

It imports nothing from armplan, so tests that use it speak only the
documented protocol (docs/protocol.md), as any client in any language would.
"""

from __future__ import annotations

import json
import socket

import zenoh

__all__ = ["client_session", "free_port", "query"]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def client_session(connect: list[str], user: str | None = None,
                   password: str | None = None, pinned: bool = False) -> zenoh.Session:
    """A peer session to ``connect``; ``pinned``: a Zenoh *client* session,
    which links to the first of those endpoints that answers and to nothing
    else, so that everything it sends to the others passes through the one
    it reached (as the role configs of `armplan credentials` connect)."""
    config = zenoh.Config()
    config.insert_json5("mode", '"client"' if pinned else '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(connect))
    # A test opens its sessions while the processes start: retry a socket
    # that does not listen yet every 0.1-0.5 s, not Zenoh's 1-4 s.
    config.insert_json5("connect/retry", json.dumps(
        {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}))
    if user is not None:
        config.insert_json5("transport/auth/usrpwd",
                            json.dumps({"user": user, "password": password}))
    return zenoh.open(config)


def query(session: zenoh.Session, key: str, body, timeout: float = 60.0) -> list[tuple[str, dict]]:
    payload = body if isinstance(body, bytes) else json.dumps(body).encode()
    out = []
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            out.append(("ok", json.loads(reply.ok.payload.to_bytes())))
        else:
            out.append(("err", json.loads(reply.err.payload.to_bytes())))
    return out
