"""resolve(): exact values only where the bounds cannot decide, and the
right first contact and minimum."""

from __future__ import annotations

import numpy as np
import pytest

from collision.blocks import Block, resolve


def _block(rows, lower, upper, exact, calls):
    rows, lower, upper = np.array(rows), np.array(lower, float), np.array(upper, float)
    exact = np.array(exact, float)

    def evaluate(pos):
        calls.extend(int(p) for p in pos)
        return exact[pos]

    return Block(rows, np.arange(len(rows)), lower, upper, evaluate)


def test_minimum_needs_only_candidates_below_the_least_upper_bound():
    calls: list[int] = []
    block = _block(
        rows=[0, 1, 2, 3],
        lower=[0.01, 0.02, 0.05, 0.2],
        upper=[0.03, 0.02, 0.09, np.inf],
        exact=[0.025, 0.02, 0.06, 0.3],
        calls=calls,
    )
    first, minimum = resolve([block], None)
    assert first is None
    assert (minimum.row, minimum.distance_m) == (1, 0.02)
    assert calls == [0]  # entry 1 is exact already, 2 and 3 cannot be the minimum


@pytest.mark.parametrize(
    "lower, upper, exact, first_row",
    [
        ([0.001, 0.0, 0.01], [0.01, 0.001, 0.02], [0.006, 0.0005, 0.015], 1),  # doubt, then proof
        ([0.001, 0.0, 0.01], [0.01, 0.001, 0.02], [0.004, 0.0005, 0.015], 0),  # doubt resolved
        ([0.006, 0.007, 0.001], [0.01, 0.01, 0.01], [0.007, 0.008, 0.009], None),  # all free
    ],
)
def test_first_contact(lower, upper, exact, first_row):
    calls: list[int] = []
    block = _block([0, 1, 2], lower, upper, exact, calls)
    first, minimum = resolve([block], 0.005)
    if first_row is None:
        assert first is None
    else:
        assert first.row == first_row and first.distance_m == exact[first_row]
    assert minimum.distance_m == min(exact)


def test_first_contact_reports_the_closest_pair_of_its_sample():
    calls: list[int] = []
    block = _block(
        rows=[0, 3, 3, 3],
        lower=[0.02, 0.001, -0.01, 0.004],
        upper=[0.02, 0.001, 0.003, 0.01],
        exact=[0.02, 0.001, -0.002, 0.0045],
        calls=calls,
    )
    first, minimum = resolve([block], 0.005)
    assert (first.row, first.pair, first.distance_m) == (3, 2, -0.002)
    assert (minimum.row, minimum.pair) == (3, 2)


def test_no_entries():
    assert resolve([], 0.005) == (None, None)
