"""Planners built once in the planner's forkserver, for every worker it forks.

With ``$ARMPLAN_PRELOAD_SCENE`` set when the forkserver starts
(:func:`planner.pool.start_forkserver`), importing this module there builds
a :class:`~planner.plan.Planner` for that scene file: its IK map, and its
NLPs loaded from the cache (what the seed's certificate evaluates for the
moves that carry nothing, or with ``$ARMPLAN_PRELOAD_CARRYING`` all a
pick-and-place needs, solvers included). Nothing is
solved here, so no solver's threads exist when the workers fork. A worker
that plans in the same scene (the same file, contents and totems) starts
with it (:func:`preloaded`) instead of loading the NLPs itself, 0.2 s per
shape. A scene that fails to load is left to the workers, which say why.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from planner.scene_ref import scene_ref

__all__ = ["PRELOAD_CARRYING_ENV", "PRELOAD_SCENE_ENV", "preloaded"]

log = logging.getLogger(__name__)

PRELOAD_SCENE_ENV = "ARMPLAN_PRELOAD_SCENE"
"""A scene file whose planner the forkserver builds once (its IK map and
NLPs loaded): every worker forked from it starts with them."""
PRELOAD_CARRYING_ENV = "ARMPLAN_PRELOAD_CARRYING"
"""Set: the preloaded planner loads the carrying NLPs too, and every
solver (the service's first request that needs IPOPT does not wait)."""
PLANNERS: dict[tuple[Any, ...], Any] = {}
"""The preloaded planners, by :attr:`planner.scene_ref.SceneRef.key`."""


def preloaded(scene: Any) -> Any:
    """The preloaded planner for ``scene``, or None: the same file, contents
    and totems, and no other change made in memory (the scenes pickle alike)."""
    if not PLANNERS:
        return None
    import pickle

    from scenes.exceptions import ArmplanError

    try:
        ref, _ = scene_ref(scene)
    except ArmplanError:  # a scene made in memory: nothing can match
        return None
    planner = PLANNERS.get(ref.key)
    if planner is None or pickle.dumps(planner.scene) != pickle.dumps(scene):
        return None
    return planner


def _preload(path: str, carrying: bool) -> None:
    from planner.plan import Planner

    try:
        ref, scene = scene_ref(path)
        planner = Planner(scene)
        # The service (carrying) loads every solver now; the map, whose free
        # moves are answered by the seed's certificate, when one is needed.
        planner.load_nlps(carrying=carrying, solvers=carrying)
    except Exception as error:  # the workers load it again and say what is wrong
        log.warning("preloading %s failed: %s", path, error)
        return
    PLANNERS[ref.key] = planner


if os.environ.get(PRELOAD_SCENE_ENV):
    _preload(os.environ[PRELOAD_SCENE_ENV], bool(os.environ.get(PRELOAD_CARRYING_ENV)))
