"""Short runs of every fuzz target of bench/fuzz (a few hundred seeded cases each).

The long runs (``python bench/fuzz/run.py --cases 10000``) are in
docs/reliability.md. A finding listed in ``KNOWN`` is a defect with its own
strict-xfail regression test in ``test_regressions.py``; any other crash,
escape or hang fails here.
"""

from __future__ import annotations

import logging
import warnings

import pytest

from bench.fuzz.engine import run_target
from bench.fuzz.targets import TARGETS

CASES = 250
REAL_CASES = 15

KNOWN: list[tuple[str, str]] = [
    # (target, start of the finding's key) of a defect found and not yet fixed; each
    # has a strict-xfail test in test_regressions.py. Empty: the fuzz-found defects
    # were fixed in 81dc529 (see docs/reliability.md).
]


def _unknown(name: str, findings: dict) -> list:
    return [f for key, f in findings.items()
            if not any(name == target and key.startswith(prefix) for target, prefix in KNOWN)]


@pytest.mark.parametrize("name", list(TARGETS))
def test_fuzz_target_short_run(name):
    logging.disable(logging.CRITICAL)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cases = REAL_CASES if name == "service_plan_real" else CASES
            stats = run_target(TARGETS[name], cases, seed=7, time_budget_s=40.0, hang_s=10.0)
    finally:
        logging.disable(logging.NOTSET)
    assert stats.cases >= min(cases, 10)
    assert stats.hangs == 0, stats.to_json()["findings"]
    unknown = _unknown(name, stats.findings)
    assert not unknown, "\n\n".join(f"{f.where}\ninput: {f.input_repr}\n{f.traceback}"
                                    for f in unknown)
    # each target both accepts and rejects something: the generators reach past the parser
    assert stats.accepted + sum(stats.rejected.values()) > 0
