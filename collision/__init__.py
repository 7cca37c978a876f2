"""armplan collision package: FCL-backed models of the arm and the table
world, and a checker for configurations and whole paths (see
:mod:`collision.checker`). Knows nothing of the optimizer or of Zenoh."""

import logging

from collision.checker import (
    CheckerOptions,
    Clearance,
    CollisionChecker,
    PathCheck,
    PathPoint,
)
from collision.exceptions import InvalidWorld, UnknownCollisionName
from collision.geometry import GRASPED_TOTEM, TABLE, totem_name
from collision.world import WorldState

__all__ = [
    "GRASPED_TOTEM",
    "TABLE",
    "CheckerOptions",
    "Clearance",
    "CollisionChecker",
    "InvalidWorld",
    "PathCheck",
    "PathPoint",
    "UnknownCollisionName",
    "WorldState",
    "totem_name",
]

logging.getLogger(__name__).addHandler(logging.NullHandler())
