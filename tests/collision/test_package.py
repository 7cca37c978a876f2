"""The collision package's boundaries: its public names, and no optimizer or
Zenoh imports (collision knows nothing of either)."""

from __future__ import annotations

import subprocess
import sys

import collision


def test_public_names():
    for name in collision.__all__:
        assert hasattr(collision, name), name


def test_imports_neither_casadi_nor_zenoh():
    code = (
        "import sys, collision.checker, collision.geometry; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('casadi', 'zenoh')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
