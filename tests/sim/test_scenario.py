"""Scenario validation, group assignment, seeded draws and the paper-format init loader."""

import numpy as np
import pytest

from agent.errors import ConfigError
from sim.scenario import (
    Scenario,
    draw_initial_positions,
    is_connected,
    load_initial_positions,
    min_separation,
)


def test_groups_are_contiguous_blocks():
    np.testing.assert_array_equal(Scenario(10, 3).groups, [0, 0, 0, 0, 1, 1, 1, 2, 2, 2])


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_robots": 3, "n_groups": 5}, "robots"),
        ({"n_robots": 10, "n_groups": 2, "radius_m": -1.0}, "radius_m"),
        ({"n_robots": 10, "n_groups": 2, "dim": 4}, "dim"),
        ({"n_robots": 10, "n_groups": 2, "task": "dance"}, "task"),
        ({"n_robots": 10, "n_groups": 2, "d_same_m": float("nan")}, "d_same_m"),
        ({"n_robots": 10, "n_groups": 2, "d_same_m": 0.1}, "d_same_m"),
    ],
)
def test_bad_values_are_refused_naming_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        Scenario(**kwargs)


@pytest.mark.parametrize("dim", [2, 3])
def test_seeded_draws_are_reproducible_connected_and_separated(dim):
    scenario = Scenario(30, 3, dim=dim)
    a = draw_initial_positions(scenario, 4, seed=7)
    np.testing.assert_array_equal(a, draw_initial_positions(scenario, 4, seed=7))
    assert not np.array_equal(a, draw_initial_positions(scenario, 4, seed=8))
    for pos in a:
        assert is_connected(pos, scenario.radius_m)
        assert min_separation(pos) >= 0.1
        assert np.linalg.norm(pos, axis=1).max() <= scenario.spread_m


def test_impossible_draw_gives_a_clear_error():
    with pytest.raises(ConfigError, match="radius_m"):
        draw_initial_positions(Scenario(50, 2, radius_m=0.2), 1, seed=0, max_attempts=5)


def test_loader_transposes_the_paper_layout(tmp_path):
    raw = np.arange(3 * 2 * 4, dtype=float).reshape(3, 2, 4)  # (S, D, N)
    path = tmp_path / "inits.npy"
    np.save(path, raw)
    pos = load_initial_positions(path, Scenario(4, 2), n_trials=2)
    assert pos.shape == (2, 4, 2)
    np.testing.assert_array_equal(pos[1, 3], raw[1, :, 3])


@pytest.mark.parametrize(
    ("array", "message"),
    [
        (np.zeros((3, 3, 4)), "shape"),
        (np.zeros((3, 4)), "shape"),
        (np.full((3, 2, 4), np.nan), "NaN"),
        (np.zeros((1, 2, 4)), "holds only 1"),
    ],
)
def test_loader_refuses_bad_files(tmp_path, array, message):
    path = tmp_path / "bad.npy"
    np.save(path, array)
    with pytest.raises(ConfigError, match=message):
        load_initial_positions(path, Scenario(4, 2), n_trials=2)


def test_loader_refuses_missing_and_non_numpy_files(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_initial_positions(tmp_path / "missing.npy", Scenario(4, 2), 1)
    junk = tmp_path / "junk.npy"
    junk.write_bytes(b"not numpy at all")
    with pytest.raises(ConfigError, match="not a numpy"):
        load_initial_positions(junk, Scenario(4, 2), 1)
