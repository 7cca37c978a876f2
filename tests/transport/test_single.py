"""The claim on a prefix (transport.single), on real Zenoh sessions: an
older claim that answers refuses a newer planner at once; one that stays
silent is waited out for the lease and refuses only if it stays; a newer
claim does not stop an older planner."""

from __future__ import annotations

import threading

import pytest

from transport.keys import Keys
from transport.single import PlannerAlreadyServing, PlannerClaim

KEYS = Keys("armplan/test")


def test_an_older_claim_that_answers_refuses_a_newer_one(endpoint, session_factory):
    first = PlannerClaim(session_factory(listen=[endpoint]), KEYS, [endpoint]).acquire()
    newer = PlannerClaim(session_factory(connect=[endpoint]), KEYS, lease_s=30.0)
    with pytest.raises(PlannerAlreadyServing) as refused:
        newer.acquire()
    assert refused.value.other["pid"] == first.info["pid"]
    assert refused.value.other["listen"] == [endpoint]
    assert "another planner already serves armplan/test (pid" in str(refused.value)
    first.confirm()  # the older one still serves


def _silent_claim(session, name: str):  # type: ignore[no-untyped-def]
    """A claim token with no one answering for it: a hung or cut-off planner."""
    return session.liveliness().declare_token(KEYS.claim_planner(name))


def test_a_silent_older_claim_refuses_once_its_lease_is_out(endpoint, session_factory):
    server = session_factory(listen=[endpoint])
    token = _silent_claim(server, "00000000000000000001-dead")  # kept: dropped, it goes
    newer = PlannerClaim(session_factory(connect=[endpoint]), KEYS, answer_timeout_s=0.3,
                         lease_s=1.0)
    with pytest.raises(PlannerAlreadyServing) as refused:
        newer.acquire()
    assert refused.value.other == {"claim": "00000000000000000001-dead"}
    token.undeclare()


def test_a_silent_older_claim_that_goes_is_no_refusal(endpoint, session_factory):
    server = session_factory(listen=[endpoint])
    token = _silent_claim(server, "00000000000000000001-dead")
    threading.Timer(0.8, token.undeclare).start()  # its session's lease ran out
    PlannerClaim(session_factory(connect=[endpoint]), KEYS, answer_timeout_s=0.3,
                 lease_s=10.0).acquire().confirm()
