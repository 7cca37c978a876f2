"""Robot and scene files shipped with armplan (data, found from a checkout
and from an installed copy alike)."""

from pathlib import Path

__all__ = ["DEFAULT_ROBOT", "DEFAULT_SCENE", "SCENES_DIR"]

SCENES_DIR = Path(__file__).resolve().parent
DEFAULT_SCENE = SCENES_DIR / "lab.toml"
DEFAULT_ROBOT = SCENES_DIR / "mx28_arm.toml"
