"""Key expressions of the armplan protocol, under one prefix.

Default prefix ``armplan/<robot name>``. What a key lets a client do is
told by its place, so that Zenoh access control (which sees keys, message
kinds and the authenticated user, never payloads) can grant reading and
commanding apart:

- **reads**, anywhere but under ``command/``: the planner's queryables
  ``plan`` (planning only: ``execute`` is refused there), ``ik``, ``map``
  and ``world`` (get only); the topics ``state`` and ``status`` (the driver
  publishes), ``world/changes``, ``tasks/progress`` and ``tasks/result`` (the
  planner publishes; ``tasks/result`` is also a queryable: an executed
  chain's record by its execution id); the liveliness tokens ``alive/planner`` and ``alive/driver``.
- **commands**, under ``<prefix>/command/``: ``command/plan`` (a plan
  request that may execute) and ``command/world`` (get or put the world) on
  the planner; ``command/execute`` (a trajectory), ``command/reset`` and
  ``command/stop`` (a topic) on the driver.

``claim/planner/*`` holds one liveliness token per planner that is starting
or serving, so that a second planner on the same prefix can see the first
(:mod:`transport.single`).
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

    # --- reads ------------------------------------------------------------------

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
    def task_result(self) -> str:
        """An executed chain's end (topic), and its record by execution id
        (queryable)."""
        return self._key("tasks/result")

    @property
    def state(self) -> str:
        return self._key("state")

    @property
    def status(self) -> str:
        return self._key("status")

    @property
    def executions(self) -> str:
        """The driver's queryable: how an execution ended, by its id."""
        return self._key("executions")

    @property
    def alive_planner(self) -> str:
        return self._key("alive/planner")

    @property
    def alive_driver(self) -> str:
        return self._key("alive/driver")

    @property
    def alive_any(self) -> str:
        return self._key("alive/**")

    # --- commands ---------------------------------------------------------------

    @property
    def command_plan(self) -> str:
        """A plan request that may execute (``execute: true``)."""
        return self._key("command/plan")

    @property
    def command_world(self) -> str:
        """Get or put the world."""
        return self._key("command/world")

    @property
    def execute(self) -> str:
        """The driver's queryable that takes a trajectory to run."""
        return self._key("command/execute")

    @property
    def reset(self) -> str:
        return self._key("command/reset")

    @property
    def stop(self) -> str:
        return self._key("command/stop")

    @property
    def sim_fault(self) -> str:
        """``armplan driver --sim`` only: a fault for its emulated bus (no
        role of the access-controlled setup may query it)."""
        return self._key("sim/fault")

    # --- one planner per prefix -------------------------------------------------

    def claim_planner(self, claim: str) -> str:
        return self._key(f"claim/planner/{claim}")

    @property
    def claims_planner(self) -> str:
        return self._key("claim/planner/*")
