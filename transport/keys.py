"""Key expressions of the armplan protocol, under one prefix.

Default prefix ``armplan/<robot name>``. Queryables: ``plan``, ``ik``,
``map``, ``world`` (planner), ``execute`` and ``reset`` (driver). Topics: ``stop`` (driver
subscribes), ``state`` (driver publishes at 50 Hz), ``status`` (driver
publishes on change and at 1 Hz), ``world/changes`` (planner publishes every
new world revision), ``tasks/progress`` (planner publishes each task of a
chain as it ends). Liveliness tokens: ``alive/planner`` and ``alive/driver``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Keys"]


@dataclass(frozen=True)
class Keys:
    """The key expressions for one robot."""

    prefix: str

    @classmethod
    def for_robot(cls, robot_name: str, prefix: str | None = None) -> Keys:
        return cls(prefix or f"armplan/{robot_name}")

    def _key(self, name: str) -> str:
        return f"{self.prefix}/{name}"

    @property
    def plan(self) -> str:
        return self._key("plan")

    @property
    def ik(self) -> str:
        return self._key("ik")

    @property
    def map(self) -> str:
        return self._key("map")

    @property
    def world(self) -> str:
        return self._key("world")

    @property
    def world_changes(self) -> str:
        return self._key("world/changes")

    @property
    def task_progress(self) -> str:
        return self._key("tasks/progress")

    @property
    def execute(self) -> str:
        return self._key("execute")

    @property
    def reset(self) -> str:
        return self._key("reset")

    @property
    def stop(self) -> str:
        return self._key("stop")

    @property
    def state(self) -> str:
        return self._key("state")

    @property
    def status(self) -> str:
        return self._key("status")

    @property
    def alive_planner(self) -> str:
        return self._key("alive/planner")

    @property
    def alive_driver(self) -> str:
        return self._key("alive/driver")

    @property
    def alive_any(self) -> str:
        return self._key("alive/**")
