"""Reply times and the reply timeout they set; late replies told from lost ones."""

from __future__ import annotations

import pytest

from driver.replies import MARGIN, MIN_SAMPLES, WINDOW, ReplyTimes

SDK_S = 0.015  # the SDK's own timeout of a bulk read at LATENCY_TIMER 6 ms [s]


def test_the_sdk_timeout_stands_until_replies_are_measured() -> None:
    replies = ReplyTimes(max_timeout_s=0.1)
    assert replies.timeout_s(SDK_S) == SDK_S
    for _ in range(MIN_SAMPLES - 1):
        replies.replied(0.012)
    assert replies.timeout_s(SDK_S) == SDK_S
    replies.replied(0.012)
    assert replies.timeout_s(SDK_S) == pytest.approx(MARGIN * 0.012)


def test_fast_replies_never_shorten_the_sdk_timeout() -> None:
    replies = ReplyTimes(max_timeout_s=0.1)
    for _ in range(WINDOW):
        replies.replied(0.001)
    assert replies.timeout_s(SDK_S) == SDK_S


def test_slow_replies_stretch_the_timeout_up_to_its_cap() -> None:
    replies = ReplyTimes(max_timeout_s=0.05)
    for _ in range(WINDOW):
        replies.replied(0.040)
    assert replies.timeout_s(SDK_S) == 0.05
    assert replies.timeout_s(0.2) == 0.2  # a larger SDK timeout (its own latency) still wins


def test_a_timeout_doubles_the_wait_until_a_reply_comes_in_time() -> None:
    replies = ReplyTimes(max_timeout_s=0.1)
    replies.timed_out(3, SDK_S)
    assert replies.timeout_s(SDK_S) == pytest.approx(2 * SDK_S)
    replies.timed_out(3, 2 * SDK_S)
    replies.timed_out(3, 4 * SDK_S)
    assert replies.timeout_s(SDK_S) == pytest.approx(0.1)  # 8 x 15 ms, capped
    replies.replied(0.030)
    assert replies.timeout_s(SDK_S) == pytest.approx(MARGIN * 0.030)  # what the slow one needed
    replies.replied(0.002)
    assert replies.timeout_s(SDK_S) == SDK_S  # a fast reply ends the back-off


def test_a_reply_found_after_its_timeout_is_late() -> None:
    replies = ReplyTimes(max_timeout_s=0.1)
    replies.timed_out(3, SDK_S)
    replies.timed_out(3, SDK_S)
    assert replies.counts().lost == 2  # unresolved: lost until heard
    assert not replies.settle(b"\xff\xff\x02\x0a\x00")  # servo 2's status: not the one awaited
    assert replies.settle(b"\x00\xff\xff\x03\x0a\x00")
    counts = replies.counts()
    assert (counts.late, counts.lost) == (2, 0)
    assert not replies.settle(b"\xff\xff\x03")  # nothing awaited any more


def test_a_reply_that_never_came_is_lost_once_the_bus_answers_again() -> None:
    replies = ReplyTimes(max_timeout_s=0.1)
    replies.timed_out(4, SDK_S)
    replies.replied(0.002)
    counts = replies.counts()
    assert (counts.ok, counts.late, counts.lost) == (1, 0, 1)
    replies.timed_out(4, SDK_S)
    replies.forget()  # the port was reopened
    assert replies.counts().lost == 2
    assert replies.counts(SDK_S).timeout_s == pytest.approx(2 * SDK_S)


def test_the_cap_must_be_positive() -> None:
    with pytest.raises(ValueError, match="max_timeout_s"):
        ReplyTimes(max_timeout_s=0.0)
