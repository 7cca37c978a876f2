"""Zenoh credentials for the access-controlled setup, and the refusal of
the shipped placeholders.

Every config is made here, from the roles of :mod:`transport.roles`.
``deploy/zenoh/`` ships them with placeholder passwords (``change-me-...``;
a test keeps them equal to :func:`render_configs`): a user who copies them
as they are would run the arm with passwords anyone can read in this
repository. ``armplan credentials DIR`` writes the dictionary and the
configs with random passwords (Python's :mod:`secrets`), each file
readable by its owner only (mode 0600), and says what to copy where;
``armplan serve`` and ``armplan driver`` refuse a config that still holds a
placeholder, naming the file and the fix.
"""

from __future__ import annotations

import json
import re
import secrets
from pathlib import Path
from typing import Any

from scenes.exceptions import ConfigError
from transport.config import CONNECT_RETRY, write_private
from transport.roles import CLIENT_ROLES, access_control

__all__ = ["PLACEHOLDER", "USERS", "check_no_placeholder", "render_configs", "write_credentials"]

PLACEHOLDER = "change-me"
"""The prefix of every shipped placeholder password."""
USERS = ("planner", "driver", *CLIENT_ROLES)
"""The accounts: the planner and the driver (the services), and the roles
people and programs log in as (:mod:`transport.roles`)."""
DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
RUNTIME_DIR = "/run/armplan"
"""The service account's runtime directory (systemd's ``RuntimeDirectory``,
mode 0700), where the driver's Unix socket for the planner lives."""
DRIVER_TCP = "tcp/127.0.0.1:7448"
PLANNER_TCP = "tcp/127.0.0.1:7447"
_SCOUTING = {"multicast": {"enabled": False},
             "gossip": {"enabled": True, "autoconnect": {"router": [], "peer": []}}}
"""No multicast, and the services connect only where their config says
(no gossip autoconnect): the planner reaches the driver on its Unix
socket and on nothing else (the link that tells the driver apart,
:mod:`transport.roles`)."""
_HEADERS = {
    "driver.json5": """The driver's session: it listens on a Unix socket in the service
account's 0700 runtime directory (for the planner, which runs as that
account) and on TCP loopback (for other accounts, who must log in: a
session without valid credentials cannot connect). Only the planner may
query <prefix>/command/execute; roles in docs/ops.md.""",
    "planner.json5": """The planner's session: it connects to the driver's Unix socket (which
tells it the driver from everyone else: no other account can bind it)
and listens on TCP loopback for clients, who must log in. What each role
may do: docs/ops.md.""",
    "planner-remote-tls.json5": """The planner on another machine: TLS with certificates plus
the same user/password authentication. Put the lab PC's address in connect, the
CA and this machine's certificate in the paths below (docs/ops.md). The
driver is known by its certificate's common name (lab-pc.local).""",
}
_CLIENT_HEADERS = {
    "observer": "reads: plans without executing, the world, the driver's state",
    "operator": "reads, resets a fault (armplan driver reset), stops the arm",
    "commander": "reads, stops, executes plans and puts the world (on <prefix>/command/...)",
}


def _auth(user: str, password: str, dictionary: str | None) -> dict[str, Any]:
    usrpwd: dict[str, Any] = {"user": user, "password": password}
    if dictionary is not None:
        usrpwd["dictionary_file"] = dictionary
    return {"auth": {"usrpwd": usrpwd}}


def render_configs(passwords: dict[str, str], runtime_dir: str = RUNTIME_DIR,
                   dictionary: str = "credentials.txt") -> dict[str, str]:
    """Every config of the access-controlled setup, as the text of its file.

    Args:
        passwords: Every user's password (:data:`USERS`).
        runtime_dir: Where the driver's Unix socket for the planner is.
        dictionary: The credentials file the services read (relative to
            their working directory, or absolute).
    """
    socket = f"unixsock-stream/{runtime_dir}/driver.sock"
    configs: dict[str, dict[str, Any]] = {
        "driver.json5": {
            "mode": "peer", "listen": {"endpoints": [socket, DRIVER_TCP]},
            "connect": {"endpoints": []}, "scouting": _SCOUTING,
            "transport": _auth("driver", passwords["driver"], dictionary),
            "access_control": access_control("driver")},
        "planner.json5": {
            "mode": "peer", "listen": {"endpoints": [PLANNER_TCP]},
            "connect": {"endpoints": [socket]}, "scouting": _SCOUTING,
            "transport": _auth("planner", passwords["planner"], dictionary),
            "access_control": access_control("planner")},
        "planner-remote-tls.json5": {
            "mode": "peer", "listen": {"endpoints": ["tls/0.0.0.0:7447"]},
            "connect": {"endpoints": ["tls/lab-pc.local:7448"]}, "scouting": _SCOUTING,
            "transport": {"link": {"tls": {
                "root_ca_certificate": "/etc/armplan/tls/ca.pem",
                "listen_private_key": "/etc/armplan/tls/planner-key.pem",
                "listen_certificate": "/etc/armplan/tls/planner.pem",
                "enable_mtls": True,
                "connect_private_key": "/etc/armplan/tls/planner-key.pem",
                "connect_certificate": "/etc/armplan/tls/planner.pem"}},
                **_auth("planner", passwords["planner"], "/etc/armplan/zenoh/credentials.txt")},
            "access_control": access_control("planner", driver_common_name="lab-pc.local")},
    }
    headers = dict(_HEADERS)
    for role in CLIENT_ROLES:
        name = f"{role}.json5"
        configs[name] = {"mode": "client",
                         # A client waits up to 30 s at start for the planner or the
                         # driver to answer (a viewer started beside them), then fails.
                         "connect": {"endpoints": [PLANNER_TCP, DRIVER_TCP],
                                     "timeout_ms": 30_000, "retry": CONNECT_RETRY},
                         "scouting": _SCOUTING,
                         "transport": _auth(role, passwords[role], None)}
        headers[name] = (f"A client session as {role}: {_CLIENT_HEADERS[role]}. A\n"
                         "Zenoh client links to the first endpoint that answers (the planner,\n"
                         "else the driver), which passes on what the role may send.")
    header = ("Written by `armplan credentials DIR` (the shipped deploy/zenoh/ copies hold\n"
              "placeholder passwords the services refuse).\n")
    return {name: "".join(f"// {line}".rstrip() + "\n"
                          for line in (headers[name] + "\n" + header).splitlines())
            + json.dumps(config, indent=2) + "\n"
            for name, config in configs.items()}


def check_no_placeholder(config_file: str | Path) -> None:
    """Refuse a Zenoh config (or the dictionary it names) that holds a shipped
    placeholder password.

    Raises:
        ConfigError: Naming the file and what to run instead.
    """
    import zenoh

    path = Path(config_file)
    try:
        config = zenoh.Config.from_file(str(path))
    except Exception:  # unreadable: open_session says why
        return
    fix = "run `armplan credentials DIR` and use the configs it writes (docs/ops.md)"
    password = json.loads(config.get_json("transport/auth/usrpwd/password") or "null")
    if isinstance(password, str) and password.startswith(PLACEHOLDER):
        raise ConfigError(str(path), "transport.auth.usrpwd.password",
                          f"still the shipped placeholder {password!r}: {fix}")
    dictionary = json.loads(config.get_json("transport/auth/usrpwd/dictionary_file") or "null")
    if isinstance(dictionary, str):
        entries = Path(dictionary)
        if entries.is_file() and re.search(rf":{PLACEHOLDER}", entries.read_text()):
            raise ConfigError(str(entries), "<file>",
                              f"holds the shipped placeholder passwords: {fix}")


def write_credentials(directory: str | Path, runtime_dir: str = RUNTIME_DIR) -> dict[str, Path]:
    """Random passwords for every account, the dictionary and the configs
    with them (:func:`render_configs`), in ``directory`` (created 0700;
    every file 0600). Existing files there are replaced.

    Returns:
        The files written, by name.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    passwords = {user: secrets.token_urlsafe(24) for user in USERS}
    written = {"credentials.txt": write_private(out / "credentials.txt", "".join(
        f"{user}:{passwords[user]}\n" for user in USERS))}
    for name, text in render_configs(passwords, runtime_dir).items():
        written[name] = write_private(out / name, text)
    return written
