"""The lab report's listing as bench/report_replay.py replays it, against a
trace of the listing worked out by hand (the literal numbers below come
from reading appendix A, not from the replay's code)."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from bench.report_replay import (
    Q_HOME,
    Replay,
    TaskRecord,
    from_traj_to_man,
    jtraj,
    matlab_colon,
    matlab_int32,
    report_ticks,
)
from driver.emulator import EmulatorConfig
from driver.emulator_process import EmulatorProcess
from transport.driver_cli import home_positions

RAD_PER_TICK = 2.0 * math.pi / 4096.0


def test_home_in_the_reports_ticks() -> None:
    """A.5 on A.1's home [0 1.0472 -0.5236 0.5236 0]: 1.0472 x 4096 / 2 pi =
    682.67 -> 683, 0.5236 -> 341.33 -> 341; offsets +2048, +1024, 2048 - x,
    +1024, +2048."""
    assert report_ticks(Q_HOME).tolist() == [[2048, 1707, 2389, 1365, 2048]]
    assert matlab_int32(np.array([2.5, -2.5, 0.49])).tolist() == [3, -3, 0]


def test_the_first_segment_go_home_from_home() -> None:
    """A.1's first MoveTo, the arm at home already: every joint's target
    equals its start, so each column gets the start once more: two rows,
    of which MoveTo sends the first (five writes)."""
    present = [2048, 1707, 2389, 1365, 2048, 512]
    matrix = from_traj_to_man(Q_HOME, present)
    assert matrix.tolist() == [[2048, 1707, 2389, 1365, 2048]] * 2


def test_ramps_by_hand() -> None:
    """Two rows with the same targets, +20, -5, +40 ticks away on joints
    2, 3, 4 from [2048 1707 2389 1365 2048]:

    - joint 1 and 5 (no change): the start appended per row: 3 values;
    - joint 2: 1707:8:1727 = 1707 1715 1723 (4 short of the target), then
      1723:8:1727 = 1723 alone, dropped: [1707 1707 1715 1723];
    - joint 3: 2389:-8:2384 = 2389 alone, dropped both times: [2389];
    - joint 4 (step 16): 1365 1381 1397, then 1397:16:1405 dropped:
      [1365 1365 1381 1397];
    padded to four rows with each column's last value."""
    present = [2048, 1707, 2389, 1365, 2048, 512]
    raw = np.array([0, 703, -336, 381, 0])  # 1727 - 1024, 2048 - 2384, 1405 - 1024
    q = np.vstack([raw, raw]) * RAD_PER_TICK
    assert from_traj_to_man(q, present).tolist() == [
        [2048, 1707, 2389, 1365, 2048],
        [2048, 1707, 2389, 1365, 2048],
        [2048, 1715, 2389, 1381, 2048],
        [2048, 1723, 2389, 1397, 2048],
    ]


def test_jtraj_starts_one_step_in() -> None:
    """jtraj over time = 1:51 scales t = k/51: the first row is at
    s(1/51) = 10/51^3 - 15/51^4 + 6/51^5 = 7.3186e-5, the last at 1."""
    rows = jtraj(np.zeros(1), np.ones(1))
    assert rows.shape == (51, 1)
    assert rows[0, 0] == pytest.approx(7.3186e-5, rel=1e-4)
    assert rows[-1, 0] == 1.0


def test_the_lift_and_the_gripper_ramps() -> None:
    """A.1's lift: P:8:P+300 is 38 values, ending 296 up (or down); A.9's
    close from open: 512:-5:0 is 103 values, ending at 2."""
    up = matlab_colon(1800, 8, 2100)
    assert (len(up), up[0], up[-1]) == (38, 1800, 2096)
    down = matlab_colon(1800, -8, 1500)
    assert (len(down), down[-1]) == (38, 1504)
    close = matlab_colon(512, -5, 0)
    assert (len(close), close[-1]) == (103, 2)
    assert matlab_colon(512, 0, 512) == []  # open when open: A.9 sends the present position


def test_the_first_segment_on_the_emulated_bus(robot) -> None:
    """Executed through the real SDK: six reads, two rows, five writes."""
    with tempfile.TemporaryDirectory(prefix="armplan-report-") as folder:
        emulator = EmulatorProcess(EmulatorConfig(positions=home_positions(robot),
                                                  link=str(Path(folder) / "tty")))
        replay = Replay(robot, emulator.path)
        try:
            record = TaskRecord()
            replay.begin(record, "home")
            present = replay.read_positions()
            assert present == [2048, 1707, 2389, 1365, 2048, 512]
            replay.move_to(from_traj_to_man(Q_HOME, present))
            (segment,) = record.segments
            assert (segment.rows, segment.writes, segment.reads) == (2, 5, 6)
            assert record.rows_sent == 1
        finally:
            replay.close()
            emulator.stop()
