"""The NLP cache: a second process's optimizer loads what the first built and
solves the same; a corrupt, truncated or foreign entry is rebuilt, never
deserialized; another option is another entry."""

from __future__ import annotations

import numpy as np
import pytest

from planner.ik import solve_ik
from planner.nlp_cache import NlpCache
from planner.optimize import GoalKind, OptimizerOptions, ProblemShape, TrajectoryOptimizer

SHAPE = ProblemShape(False, GoalKind.JOINTS)


def _optimizer(scene, directory, options=None):
    return TrajectoryOptimizer(scene.robot, scene.table_z_m, options,
                               fold_clearance_m=scene.clearance_m, cache=NlpCache(directory))


def _solve(scene, optimizer):
    robot = scene.robot
    goal = solve_ik(robot, scene.grasp_position((9, 3)) + [0, 0, 0.05])[0].q
    seed = np.linspace(robot.q_home, goal, optimizer.options.knots + 1)
    obstacles = optimizer.empty_obstacles(SHAPE, scene.clearance_m)
    return optimizer.solve(SHAPE, robot.q_home, goal, seed, obstacles)


@pytest.fixture(scope="module")
def built(scene, tmp_path_factory):
    directory = tmp_path_factory.mktemp("nlp")
    optimizer = _optimizer(scene, directory)
    solution = _solve(scene, optimizer)
    assert (optimizer.builds, optimizer.loads, optimizer.cache.stores) == (1, 0, 1)
    return directory, solution


def test_a_second_optimizer_loads_and_solves_the_same(scene, built):
    directory, first = built
    optimizer = _optimizer(scene, directory)
    second = _solve(scene, optimizer)
    assert (optimizer.builds, optimizer.loads) == (0, 1)
    assert second.success and first.success
    assert np.array_equal(second.q, first.q)  # the same NLP, bit for bit
    assert second.iterations == first.iterations


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage"])
def test_a_damaged_entry_is_rebuilt_never_trusted(scene, built, tmp_path, damage, caplog):
    directory, first = built
    (entry,) = list(directory.glob("*.npz"))
    copy = tmp_path / entry.name
    data = bytearray(entry.read_bytes())
    if damage == "flip":  # inside the compressed solver: the checksum catches it
        data[len(data) // 2] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 3]
    else:
        data = bytearray(b"not an npz file at all")
    copy.write_bytes(bytes(data))
    optimizer = _optimizer(scene, tmp_path)
    solution = _solve(scene, optimizer)
    # The certificate's functions are read first, the solver at its first use
    # (a flipped byte in the middle of the file is in the solver's part).
    optimizer.load_solver(SHAPE)
    # Built once, and then not counted as loaded too (a damaged solver is
    # found after its certificate's functions were read).
    assert (optimizer.builds, optimizer.loads, optimizer.cache.rejected) == (1, 0, 1)
    assert np.array_equal(solution.q, first.q)
    assert "unusable" in caplog.text
    # ... and replaced by a good entry, which the next process loads, solver too
    again = _optimizer(scene, tmp_path)
    _solve(scene, again)
    again.load_solver(SHAPE)
    assert (again.builds, again.loads, again.cache.rejected) == (0, 1, 0)


def test_a_process_that_needs_no_solve_never_loads_the_solver(scene, built):
    # The seed's certificate answers this move: only its two functions are
    # read and deserialized; IPOPT's function is loaded at its first solve.
    directory, first = built
    optimizer = _optimizer(scene, directory)
    problem = optimizer._problem(SHAPE)
    assert _solve(scene, optimizer).status == "Seed_Is_Optimal"
    assert problem._solver is None
    solved = optimizer.solve(SHAPE, scene.robot.q_home, first.q[-1], first.q,
                             optimizer.empty_obstacles(SHAPE, scene.clearance_m), certify=False)
    assert solved.success and problem._solver is not None and optimizer.builds == 0


def test_other_options_are_another_entry(scene, built):
    directory, _ = built
    optimizer = _optimizer(scene, directory, OptimizerOptions(weight_length=2.0))
    _solve(scene, optimizer)
    assert (optimizer.builds, optimizer.loads) == (1, 0)
    assert len(list(directory.glob("*.npz"))) >= 2


def test_no_directory_means_no_cache(scene, monkeypatch, tmp_path):
    monkeypatch.setenv("ARMPLAN_CACHE_DIR", "off")
    assert NlpCache.default().directory is None
    monkeypatch.setenv("ARMPLAN_CACHE_DIR", str(tmp_path))
    assert NlpCache.default().directory == tmp_path
    monkeypatch.delenv("ARMPLAN_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert NlpCache.default().directory == tmp_path / "armplan" / "nlp"


def test_a_store_keeps_only_the_most_recently_used_entries(tmp_path):
    import os

    from planner.nlp_cache import KEEP

    cache = NlpCache(tmp_path)
    keys = [cache.key(n=str(n)) for n in range(KEEP + 3)]
    for age, key in enumerate(keys[:KEEP]):
        cache.store(key, {"solver": f"solver {key}"}, {"x": np.arange(3)})
        stamp = 1_000_000 + age  # stored in this order, a second apart, long ago
        os.utime(cache._path(key), (stamp, stamp))
    assert cache.load(keys[0], ("solver",)) is not None  # the oldest, but used now
    for key in keys[KEEP:]:
        cache.store(key, {"solver": f"solver {key}"}, {"x": np.arange(3)})
    kept = {p.stem for p in tmp_path.glob("*.npz")}
    assert len(kept) == KEEP
    assert keys[0] in kept and set(keys[KEEP:]) <= kept
    assert not kept & set(keys[1:4])  # the three least recently used went
