"""Collision models of the arm and the table world and the checker of
configurations and whole paths (:mod:`collision.checker`): exact closed-form
distances in numpy, python-fcl where FCL is exact and the closed forms are
not (the tilted carried totem). Knows nothing of the optimizer or of Zenoh.

May import: scenes.
"""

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
from collision.pairs import grasp_contacts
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
    "grasp_contacts",
    "totem_name",
]

logging.getLogger(__name__).addHandler(logging.NullHandler())
