"""The ground: the robot and scene files (TOML, SI units) and the code that
reads and represents them: the strict TOML loader, the robot and scene
models, forward kinematics in numpy (one DH code path that the planner also
evaluates in CasADi), the ``Trajectory`` type and the base error types.

May import: nothing of armplan's (numpy and the standard library only).
"""

from pathlib import Path

__all__ = ["DEFAULT_ROBOT", "DEFAULT_SCENE", "SCENES_DIR"]

SCENES_DIR = Path(__file__).resolve().parent
DEFAULT_SCENE = SCENES_DIR / "lab.toml"
DEFAULT_ROBOT = SCENES_DIR / "mx28_arm.toml"
