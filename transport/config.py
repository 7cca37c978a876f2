"""Zenoh session configuration: private defaults, or the user's file.

By default every process listens and connects only on Unix sockets in
:func:`private_dir`, a directory of mode 0700: only the processes of the
account that started them reach them, and multicast scouting is off. TCP
is used only when asked (``--listen tcp/...``, ``--connect``, or a config
file), and a TCP listener without a config file (which may hold access
control) is announced on start as open to every local account. A user's
Zenoh config file (JSON5, Zenoh's own format: endpoints, mode, TLS, access
control) replaces the defaults; if it does not mention multicast,
multicast stays off, so multicast is only ever on by the file's explicit
choice.
"""

from __future__ import annotations

import json
import logging
import os
import stat
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from scenes.exceptions import ConfigError

__all__ = [
    "SessionSettings",
    "announce_private",
    "endpoints",
    "open_session",
    "open_to_local_accounts",
    "private_dir",
    "private_endpoint",
    "undeclare_all",
    "warn_if_open",
    "write_client_config",
    "write_private",
    "zenoh_config",
]

CONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}
"""How often a session tries an endpoint again that did not answer."""
log = logging.getLogger(__name__)

UNIX_PATH_MAX = 107
"""The longest socket path Linux binds (``sun_path`` less its NUL) [bytes]."""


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
    """The Unix-socket endpoint (``unixsock-stream``) ``<name>.sock`` in
    :func:`private_dir`: only this user's processes can reach it. The
    planner listens on ``planner.sock``, the driver on ``driver.sock``.

    Raises:
        ConfigError: The directory is not private, or the path is longer
            than a Unix socket's (set XDG_RUNTIME_DIR to a shorter one).
    """
    path = private_dir() / f"{name}.sock"
    if len(str(path).encode()) > UNIX_PATH_MAX:
        raise ConfigError(str(path), "<socket>", f"longer than the {UNIX_PATH_MAX} bytes a "
                          "Unix socket path may have: set XDG_RUNTIME_DIR to a shorter directory")
    return f"unixsock-stream/{path}"


def endpoints(given: Sequence[str], config_file: str | None, *names: str) -> list[str]:
    """The endpoints a command listens on or connects to: the ones given;
    none with a config file (it says); else the private Unix sockets of
    ``names`` (:func:`private_endpoint`)."""
    if given:
        return list(given)
    if config_file:
        return []
    return [private_endpoint(name) for name in names]


def write_client_config(directory: Path | None = None) -> Path:
    """A Zenoh config for a client of this account's private planner and
    driver (``client.json5`` in :func:`private_dir`, mode 0600): what any
    Zenoh program, in any language, opens to reach them."""
    directory = directory or private_dir()
    text = json.dumps({
        "mode": "peer",
        "connect": {"endpoints": [f"unixsock-stream/{directory / 'planner.sock'}",
                                  f"unixsock-stream/{directory / 'driver.sock'}"]},
        "scouting": {"multicast": {"enabled": False}},
    }, indent=1)
    return write_private(directory / "client.json5", text + "\n")


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to ``path``, readable by its owner only (mode 0600,
    never briefly wider): into a temporary file beside it, not followed if
    it is a link, then renamed over ``path``, so a reader sees the old file
    or the new one and a planted symlink is replaced, never written through."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}")
    descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    with os.fdopen(descriptor, "w") as stream:
        stream.write(text)
    os.replace(temporary, path)
    return path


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
    if settings.config_file is None or "retry" not in text:
        # A service started before the one it connects to finds it within
        # 0.2-1 s of its start (Zenoh's default retries every 1-4 s).
        config.insert_json5("connect/retry", json.dumps(CONNECT_RETRY))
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
              "without --listen it listens on a Unix socket only you can reach, and a config "
              "with access control keeps others out (docs/ops.md)", file=sys.stderr, flush=True)


def announce_private(program: str, settings: SessionSettings) -> None:
    """Say where this account's clients connect: the Unix sockets listened
    on, and, on the default ones, a ready client config
    (:func:`write_client_config`)."""
    private = [e for e in settings.listen if e.startswith("unixsock-stream/")]
    if not private:
        return
    defaults = {private_endpoint("planner"), private_endpoint("driver")}
    config = (f" (a Zenoh config for them: {write_client_config()})"
              if defaults & set(private) else "")
    print(f"{program}: clients of this account connect to {', '.join(private)}{config}",
          flush=True)


def open_session(settings: SessionSettings) -> zenoh.Session:
    """Open a Zenoh session (private defaults unless a file says otherwise).

    Raises:
        ConfigError: Bad file, or an endpoint that cannot be opened.
    """
    config = zenoh_config(settings)
    try:
        return zenoh.open(config)
    except Exception as error:
        source = settings.config_file or "<defaults>"
        raise ConfigError(source, "listen/connect", f"cannot open the session: {error}") from None


def undeclare_all(entities: list[Any]) -> None:
    """Undeclare Zenoh entities (publishers, queryables, tokens...), the
    last declared first, and empty the list; one already gone with its
    session is skipped."""
    for entity in reversed(entities):
        try:
            entity.undeclare()
        except Exception:
            log.debug("undeclare failed", exc_info=True)
    entities.clear()
