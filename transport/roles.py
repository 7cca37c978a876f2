"""Who may do what: the roles of the access-controlled setup, as Zenoh ACLs.

Zenoh's access control sees the key, the message kind, its direction and
the authenticated user of the link it travels on, never the payload. So
every command travels on a key of its own (:mod:`transport.keys`) and each
role is a set of (message kinds, direction, keys):

=========== ==================================================================
role        may
=========== ==================================================================
observer    read: query plan (planning only), ik, map, world (get),
            executions; receive
            state, status, world/changes, tasks/progress; see alive/**
operator    read; query command/reset; put command/stop
commander   read; put command/stop; query command/plan (plan and execute)
            and command/world (put the world)
planner     (the planner's session, at the driver) everything: it is the
            only one that may query command/execute, and what it passes on
            from its own clients its own ACL has checked
driver      (the driver's session, at the planner) everything: the only
            source of state and status
=========== ==================================================================

Nobody else may publish ``state`` or ``status``, declare a liveliness token
or a queryable, or query ``command/execute``: the default is deny.

How each side knows the other: usrpwd authenticates the side that
connects to the side that listens, never the other way. The planner
connects to the driver with user ``planner``: the driver knows it by name.
The planner knows the driver by the link: it reaches it on a Unix socket
in the service account's 0700 runtime directory, which no other account
can bind, and no client reaches the planner on a Unix socket (clients come
over TCP, with a user). So at the planner the driver's subject is
``link_protocols: [unixsock-stream]``. A planner on another machine knows
the driver by its TLS certificate instead (``cert_common_names``).

``deploy/zenoh/`` holds these ACLs in the shipped configs (a test keeps
them equal to :func:`access_control`).
"""

from __future__ import annotations

from typing import Any

__all__ = ["CLIENT_ROLES", "access_control"]

CLIENT_ROLES = ("observer", "operator", "commander")
"""The users a person or a program logs in as (``armplan credentials``)."""

_ALL = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
        "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]
_READ_QUERIES = ["plan", "ik", "map", "world", "executions", "tasks/result"]
_READ_TOPICS = ["state", "status", "world/changes", "tasks/progress", "tasks/result"]


def _keys(names: list[str]) -> list[str]:
    return [f"armplan/*/{name}" for name in names]


def _rule(rule_id: str, flow: str, messages: list[str], names: list[str]) -> dict[str, Any]:
    return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": _keys(names)}


def _rules() -> list[dict[str, Any]]:
    """Each grant as a request in and its answer (or its routing) out."""
    return [
        _rule("peer", "ingress", _ALL, ["**"]) | {"flows": ["ingress", "egress"]},
        _rule("read-ask", "ingress", ["query"], _READ_QUERIES),
        _rule("read-answer", "egress", ["reply", "declare_queryable"], _READ_QUERIES),
        _rule("read-subscribe", "ingress", ["declare_subscriber"], _READ_TOPICS),
        _rule("read-receive", "egress", ["put"], _READ_TOPICS),
        _rule("read-alive-ask", "ingress", ["declare_liveliness_subscriber", "liveliness_query"],
              ["alive/**"]),
        _rule("read-alive-answer", "egress", ["liveliness_token", "reply"], ["alive/**"]),
        _rule("stop-send", "ingress", ["put"], ["command/stop"]),
        _rule("stop-route", "egress", ["declare_subscriber"], ["command/stop"]),
        _rule("reset-ask", "ingress", ["query"], ["command/reset"]),
        _rule("reset-answer", "egress", ["reply", "declare_queryable"], ["command/reset"]),
        _rule("command-ask", "ingress", ["query"], ["command/plan", "command/world"]),
        _rule("command-answer", "egress", ["reply", "declare_queryable"],
              ["command/plan", "command/world"]),
    ]


_READ = ["read-ask", "read-answer", "read-subscribe", "read-receive", "read-alive-ask",
         "read-alive-answer"]
_GRANTS = {
    "observer": _READ,
    "operator": _READ + ["stop-send", "stop-route", "reset-ask", "reset-answer"],
    "commander": _READ + ["stop-send", "stop-route", "command-ask", "command-answer"],
}


def access_control(side: str, driver_common_name: str | None = None) -> dict[str, Any]:
    """The ``access_control`` block of the driver's or the planner's config.

    Args:
        side: ``"driver"`` or ``"planner"``.
        driver_common_name: For a planner that reaches the driver over TLS:
            the driver certificate's common name, which then names the
            driver instead of the Unix socket.
    """
    if side == "driver":
        peer = {"id": "planner", "usernames": ["planner"]}
    elif side == "planner":
        peer = ({"id": "driver", "cert_common_names": [driver_common_name]}
                if driver_common_name else {"id": "driver", "link_protocols": ["unixsock-stream"]})
    else:
        raise ValueError(f"side must be driver or planner, got {side!r}")
    subjects = [peer] + [{"id": role, "usernames": [role]} for role in CLIENT_ROLES]
    policies = [{"subjects": [peer["id"]], "rules": ["peer"]}] + [
        {"subjects": [role], "rules": grants} for role, grants in _GRANTS.items()]
    return {"enabled": True, "default_permission": "deny", "rules": _rules(),
            "subjects": subjects, "policies": policies}
