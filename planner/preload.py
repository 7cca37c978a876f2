"""Imported by the planner's forkserver (:func:`planner.pool.start_forkserver`):
with ``$ARMPLAN_PRELOAD_SCENE`` set, the batch planner of that scene file is
built here once (its IK map, and the NLPs of moves that carry nothing
loaded from the cache), so that every worker forked from the forkserver has
them. A scene that fails to load is left to the workers, which report it.
"""

from __future__ import annotations

import logging
import os

from planner.pool import PRELOAD_SCENE_ENV

log = logging.getLogger(__name__)


def _preload(path: str) -> None:
    from planner.batch import preload

    try:
        preload(path)
    except Exception as error:  # the workers load it again and say what is wrong
        log.warning("preloading %s failed: %s", path, error)


if os.environ.get(PRELOAD_SCENE_ENV):
    _preload(os.environ[PRELOAD_SCENE_ENV])
