"""Zenoh session configuration: loopback-only defaults, or the user's file.

Defaults never leave the machine: explicit ``tcp/127.0.0.1`` endpoints and
multicast scouting off. A user's Zenoh config file (JSON5, Zenoh's own
format: endpoints, mode, TLS, access control) replaces the defaults; if it
does not mention multicast, multicast stays off, so multicast is only ever
on by the file's explicit choice.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from scenes.exceptions import ConfigError

__all__ = [
    "DEFAULT_DRIVER_ENDPOINT",
    "DEFAULT_PLANNER_ENDPOINT",
    "SessionSettings",
    "open_session",
    "zenoh_config",
]

DEFAULT_PLANNER_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_DRIVER_ENDPOINT = "tcp/127.0.0.1:7448"


@dataclass(frozen=True)
class SessionSettings:
    """Where a session listens and connects, or a Zenoh config file."""

    listen: Sequence[str] = ()
    connect: Sequence[str] = ()
    config_file: str | None = None
    mode: str = "peer"
    extra: dict[str, object] = field(default_factory=dict)
    """Further Zenoh config keys (path -> JSON value), e.g. credentials."""


def zenoh_config(settings: SessionSettings) -> zenoh.Config:
    """The Zenoh config of ``settings``.

    Raises:
        ConfigError: The file is missing or Zenoh rejects it.
    """
    if settings.config_file is not None:
        path = Path(settings.config_file)
        try:
            text = path.read_text()
            config = zenoh.Config.from_file(str(path))
        except OSError as error:
            raise ConfigError(str(path), "<file>", f"cannot read: {error}") from None
        except Exception as error:  # zenoh raises its own ZError
            raise ConfigError(str(path), "<file>", f"Zenoh rejects it: {error}") from None
        if "multicast" not in text:
            config.insert_json5("scouting/multicast/enabled", "false")
    else:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(settings.mode))
        config.insert_json5("scouting/multicast/enabled", "false")
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    if settings.config_file is not None and settings.listen:
        config.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    if settings.config_file is not None and settings.connect:
        config.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    for key, value in settings.extra.items():
        config.insert_json5(key, json.dumps(value))
    return config


def open_session(settings: SessionSettings) -> zenoh.Session:
    """Open a Zenoh session (loopback defaults unless a file says otherwise).

    Raises:
        ConfigError: Bad file, or an endpoint that cannot be opened.
    """
    config = zenoh_config(settings)
    try:
        return zenoh.open(config)
    except Exception as error:
        source = settings.config_file or "<defaults>"
        raise ConfigError(source, "listen/connect", f"cannot open the session: {error}") from None
