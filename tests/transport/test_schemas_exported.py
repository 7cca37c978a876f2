"""docs/schemas/ holds exactly what the code validates against."""

from __future__ import annotations

import json
from pathlib import Path

from transport.messages import SCHEMAS

DOCS = Path(__file__).parents[2] / "docs" / "schemas"


def test_exported_schemas_are_current():
    files = {p.stem for p in DOCS.glob("*.json")}
    assert files == set(SCHEMAS)
    for name, schema in SCHEMAS.items():
        exported = json.loads((DOCS / f"{name}.json").read_text())
        exported.pop("$schema")
        exported.pop("$id")
        assert exported == json.loads(json.dumps(schema)), f"run `armplan schemas` ({name})"
