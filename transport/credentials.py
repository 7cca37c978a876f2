"""Zenoh credentials for the access-controlled setup, and the refusal of
the shipped placeholders.

``deploy/zenoh/`` ships the configs with placeholder passwords
(``change-me-...``): a user who copies them as they are would run the arm
with passwords anyone can read in this repository. ``armplan credentials
DIR`` writes the dictionary and the configs with random passwords (Python's
:mod:`secrets`), each file readable by its owner only (mode 0600), and says
what to copy where; ``armplan serve`` and ``armplan driver`` refuse a
config that still holds a placeholder, naming the file and the fix.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from pathlib import Path

from scenes.exceptions import ConfigError

__all__ = ["PLACEHOLDER", "USERS", "check_no_placeholder", "write_credentials"]

PLACEHOLDER = "change-me"
"""The prefix of every shipped placeholder password."""
USERS = ("planner", "driver", "observer", "operator")
"""The accounts of deploy/zenoh: the planner executes, the operator resets,
the observer reads; the driver is the side that checks them."""
DEPLOY = Path(__file__).resolve().parents[1] / "deploy" / "zenoh"
CONFIGS = {"planner.json5": "planner", "driver.json5": "driver", "client.json5": "observer",
           "planner-remote-tls.json5": "planner"}
"""The configs written, and whose password each holds."""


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


def write_credentials(directory: str | Path) -> dict[str, Path]:
    """Random passwords for every account, the dictionary and the configs
    with them, in ``directory`` (created 0700; every file 0600). Existing
    files there are replaced.

    Returns:
        The files written, by name.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    passwords = {user: secrets.token_urlsafe(24) for user in USERS}
    written = {"credentials.txt": _private(out / "credentials.txt", "".join(
        f"{user}:{passwords[user]}\n" for user in USERS))}
    for name, user in CONFIGS.items():
        text = (DEPLOY / name).read_text()
        text = text.replace(f"{PLACEHOLDER}-{user}", passwords[user])
        if PLACEHOLDER in text:  # a template's other placeholder (a new user?)
            raise ConfigError(str(DEPLOY / name), "<file>", "holds a placeholder for an "
                              "account credentials does not know")
        written[name] = _private(out / name, text)
    operator = (DEPLOY / "client.json5").read_text().replace(
        f'user: "observer", password: "{PLACEHOLDER}-observer"',
        f'user: "operator", password: "{passwords["operator"]}"')
    operator = operator.replace('"tcp/127.0.0.1:7447"', '"tcp/127.0.0.1:7448"')  # the driver
    header = ("// A client (observer) session: may ask the planner and read the driver's\n"
              "// state, but not start motion on the driver directly.")
    operator = operator.replace(header, (
        "// The operator's session, to the driver: may reset it after a fault\n"
        "// (`armplan driver reset --zenoh-config operator.json5`), never execute."))
    written["operator.json5"] = _private(out / "operator.json5", operator)
    return written


def _private(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` readable by its owner only (never briefly wider)."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w") as stream:
        stream.write(text)
    path.chmod(0o600)
    return path
