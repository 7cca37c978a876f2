"""No shipped passwords: `armplan credentials` writes random ones (owner-only
files), and the service and the driver refuse the placeholders."""

from __future__ import annotations

import stat
import subprocess
import sys
from pathlib import Path

from transport.credentials import PLACEHOLDER, USERS, render_configs
from transport.roles import access_control

REPO = Path(__file__).resolve().parents[2]


def _run(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "transport.cli", *args], capture_output=True,
                          text=True, timeout=60, check=False, cwd=cwd)


def test_credentials_are_random_private_and_complete(tmp_path: Path) -> None:
    out = tmp_path / "zenoh"
    first = _run("credentials", str(out))
    assert first.returncode == 0, first.stderr
    assert "operator.json5" in first.stdout and "driver.json5" in first.stdout
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    files = sorted(out.iterdir())
    assert {f.name for f in files} == {"credentials.txt", "planner.json5", "driver.json5",
                                       "observer.json5", "operator.json5", "commander.json5",
                                       "planner-remote-tls.json5"}
    for file in files:
        assert stat.S_IMODE(file.stat().st_mode) == 0o600, file
        assert PLACEHOLDER not in file.read_text(), file
    passwords = dict(line.split(":", 1) for line in (out / "credentials.txt").read_text().split())
    assert sorted(passwords) == sorted(USERS)
    assert len(set(passwords.values())) == len(USERS)
    assert all(len(p) >= 32 for p in passwords.values())
    assert passwords["planner"] in (out / "planner.json5").read_text()
    assert passwords["operator"] in (out / "operator.json5").read_text()
    again = tmp_path / "again"
    assert _run("credentials", str(again)).returncode == 0
    assert (again / "credentials.txt").read_text() != (out / "credentials.txt").read_text()


def test_the_service_and_the_driver_refuse_the_shipped_placeholders() -> None:
    deploy = REPO / "deploy" / "zenoh"
    serve = _run("serve", "--zenoh-config", "planner.json5", cwd=deploy)
    assert serve.returncode == 2
    assert "planner.json5" in serve.stderr and "armplan credentials DIR" in serve.stderr
    driver = _run("driver", "--sim", "--zenoh-config", "driver.json5", cwd=deploy)
    assert driver.returncode == 2
    assert "driver.json5" in driver.stderr and "placeholder" in driver.stderr


def test_the_shipped_configs_are_the_ones_credentials_writes() -> None:
    """deploy/zenoh/ is render_configs with the placeholders: one source for
    the roles (transport.roles), so the shipped files cannot drift."""
    import json
    import re

    deploy = REPO / "deploy" / "zenoh"
    rendered = render_configs({user: f"{PLACEHOLDER}-{user}" for user in USERS})
    assert {p.name for p in deploy.glob("*.json5")} == set(rendered)
    for name, text in rendered.items():
        assert (deploy / name).read_text() == text, f"{name}: regenerate deploy/zenoh"
    for side in ("driver", "planner"):
        body = json.loads(re.sub(r"^//.*$", "", (deploy / f"{side}.json5").read_text(),
                                 flags=re.M))
        assert body["access_control"] == access_control(side)
        assert body["access_control"]["default_permission"] == "deny"
