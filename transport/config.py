"""Zenoh session configuration: loopback-only defaults, or the user's file.

Defaults never leave the machine: explicit ``tcp/127.0.0.1`` endpoints and
multicast scouting off. A user's Zenoh config file (JSON5, Zenoh's own
format: endpoints, mode, TLS, access control) replaces the defaults; if it
does not mention multicast, multicast stays off, so multicast is only ever
on by the file's explicit choice.
"""

from __future__ import annotations

import json
import os
import stat
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from scenes.exceptions import ConfigError, InvalidInput

__all__ = [
    "DEFAULT_DRIVER_ENDPOINT",
    "DEFAULT_PLANNER_ENDPOINT",
    "SessionSettings",
    "endpoints",
    "open_session",
    "open_to_local_accounts",
    "private_endpoint",
    "warn_if_open",
    "zenoh_config",
]

DEFAULT_PLANNER_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_DRIVER_ENDPOINT = "tcp/127.0.0.1:7448"


def private_dir() -> Path:
    """This user's directory for private sockets, mode 0700:
    ``$XDG_RUNTIME_DIR/armplan``, or ``<tmp>/armplan-<uid>`` without one.

    Raises:
        ConfigError: It exists and is not a directory of this user's that
            only they can enter (someone else may have made it to listen in).
    """
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    path = (Path(runtime) / "armplan" if runtime
            else Path(tempfile.gettempdir()) / f"armplan-{os.getuid()}")
    try:
        path.mkdir(mode=0o700, exist_ok=True)
        info = path.lstat()
    except OSError as error:
        raise ConfigError(str(path), "<dir>", f"cannot make it: {error}") from None
    if (not stat.S_ISDIR(info.st_mode) or info.st_uid != os.getuid()
            or info.st_mode & 0o077):
        raise ConfigError(str(path), "<dir>", "must be a directory of yours that only you can "
                          f"enter (mode 0700), found mode {stat.filemode(info.st_mode)} of "
                          f"uid {info.st_uid}: remove it, or set XDG_RUNTIME_DIR")
    return path


def private_endpoint(name: str) -> str:
    """A Unix-socket endpoint (``unixsock-stream``) in :func:`private_dir`:
    only this user's processes can reach it."""
    return f"unixsock-stream/{private_dir() / (name + '.sock')}"


def endpoints(given: Sequence[str], config_file: str | None, private: bool, default: str,
              name: str) -> list[str]:
    """The endpoints a command listens on or connects to: the ones given;
    none with a config file (it says); with ``private`` the Unix socket
    ``name`` (:func:`private_endpoint`); else ``default`` (TCP loopback).

    Raises:
        InvalidInput: ``private`` with endpoints or a config file.
    """
    if private and (given or config_file):
        raise InvalidInput("private", "takes no --listen, --connect or --zenoh-config "
                           "(it chooses the endpoints)")
    if given:
        return list(given)
    if config_file:
        return []
    return [private_endpoint(name)] if private else [default]


def open_to_local_accounts(settings: SessionSettings) -> list[str]:
    """The endpoints ``settings`` listens on that any local account can
    reach: TCP ones, without a config file of the user's (which may hold
    access control)."""
    if settings.config_file is not None:
        return []
    return [e for e in settings.listen if e.startswith(("tcp/", "udp/"))]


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


def warn_if_open(program: str, settings: SessionSettings) -> None:
    """Say once, on start, when any local account can reach what listens."""
    for endpoint in open_to_local_accounts(settings):
        print(f"{program}: listening on {endpoint}: any local account can connect; "
              "--private listens on a Unix socket only you can reach, and a config with "
              "access control keeps others out (docs/ops.md)", file=sys.stderr, flush=True)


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
