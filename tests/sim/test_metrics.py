"""Metrics on hand-made layouts with known values, and degenerate groups."""

import numpy as np
import pytest

from sim import metrics
from sim.scenario import Scenario

SQUARE = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
CUBE = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
TWO_GROUPS_4 = np.repeat([0, 1], 4)
TWO_GROUPS_8 = np.repeat([0, 1], 8)


def test_disjoint_hulls_have_zero_overlap():
    pos = np.concatenate([SQUARE, SQUARE + [3, 0]])[None]
    assert metrics.hull_overlap_2d(pos, TWO_GROUPS_4)[0] == 0.0


def test_unit_squares_offset_by_half_overlap_by_one_over_ordered_pairs():
    pos = np.concatenate([SQUARE, SQUARE + [0.5, 0]])[None]
    assert metrics.hull_overlap_2d(pos, TWO_GROUPS_4)[0] == pytest.approx(1.0)


def test_unit_cubes_offset_by_half_overlap_by_one_cubic_metre():
    pos = np.concatenate([CUBE, CUBE + [0.5, 0, 0]])[None]
    assert metrics.hull_overlap_3d(pos, TWO_GROUPS_8)[0] == pytest.approx(1.0)
    # The paper's x-y projection area of the same layout: 2·(0.5·1).
    assert metrics.hull_overlap_2d(pos, TWO_GROUPS_8)[0] == pytest.approx(1.0)


def test_cubes_stacked_in_height_do_not_overlap_but_their_projection_does():
    pos = np.concatenate([CUBE, CUBE + [0, 0, 2]])[None]
    assert metrics.hull_overlap_3d(pos, TWO_GROUPS_8)[0] == 0.0
    assert metrics.hull_overlap_2d(pos, TWO_GROUPS_8)[0] == pytest.approx(2.0)


def test_cube_inside_cube_overlaps_by_the_small_volume():
    pos = np.concatenate([CUBE * 4, CUBE + 1])[None]
    assert metrics.hull_overlap_3d(pos, TWO_GROUPS_8)[0] == pytest.approx(2.0)


@pytest.mark.parametrize(
    "group_b",
    [
        np.array([[0.2, 0.5], [0.8, 0.5]]),  # two points
        np.array([[0.1, 0.5], [0.5, 0.5], [0.9, 0.5]]),  # collinear, inside the square
        np.array([[0.5, 0.5]]),  # one point
    ],
)
def test_degenerate_groups_count_as_zero_overlap_in_2d(group_b):
    pos = np.concatenate([SQUARE, group_b])[None]
    groups = np.array([0] * 4 + [1] * len(group_b))
    assert metrics.hull_overlap_2d(pos, groups)[0] == 0.0


def test_degenerate_groups_count_as_zero_overlap_in_3d():
    flat = np.array([[0.2, 0.2, 0.5], [0.8, 0.2, 0.5], [0.8, 0.8, 0.5], [0.2, 0.8, 0.5]])
    pos = np.concatenate([CUBE, flat])[None]
    groups = np.array([0] * 8 + [1] * 4)
    assert metrics.hull_overlap_3d(pos, groups)[0] == 0.0


def test_components_and_the_greedy_chain_on_a_star():
    # One group: a centre with two arms at 4 m, τ = 5. Linked as one component; the greedy
    # chain jumps from the last member added and reads 2 (the over-count SPEC g describes).
    pos = np.array([[[0, 0], [4, 0], [-4, 0]]], dtype=float)
    groups = np.zeros(3, dtype=int)
    assert metrics.connected_clusters(pos, groups, link_m=5.5)[0] == 1
    assert metrics.greedy_clusters(pos, groups, tau_m=5.0)[0] == 2


def test_components_count_per_group_and_per_trial():
    near, far = [[0, 0], [1, 0]], [[0, 0], [30, 0]]
    pos = np.array([near + near, far + near, far + far], dtype=float)
    groups = np.array([0, 0, 1, 1])
    np.testing.assert_array_equal(metrics.connected_clusters(pos, groups, 5.5), [2, 3, 4])
    np.testing.assert_array_equal(metrics.greedy_clusters(pos, groups, 5.0), [2, 3, 4])


def test_average_distances_over_unique_pairs():
    pos = np.array([[[0, 0], [1, 0], [0, 3], [1, 3]]], dtype=float)
    r_same, r_diff = metrics.average_distances(pos, np.array([0, 0, 1, 1]))
    assert r_same[0] == pytest.approx(1.0)
    assert r_diff[0] == pytest.approx((6 + 2 * np.sqrt(10)) / 4)


def test_segregated_layout_succeeds_and_mixed_layout_does_not():
    scenario = Scenario(8, 2, d_same_m=5.0, d_diff_m=10.0)
    segregated = np.concatenate([SQUARE, SQUARE + [20, 0]])[None]
    mixed = np.concatenate([SQUARE, SQUARE + [0.5, 0.5]])[None]
    m = metrics.evaluate(np.concatenate([segregated, mixed]), scenario)
    np.testing.assert_array_equal(m["success"], [True, False])
    np.testing.assert_array_equal(m["components"], [2, 2])


def test_aggregation_success_is_same_group_farther_than_cross_group():
    scenario = Scenario(4, 2, task="aggregation")
    mixed = np.array([[[0, 0], [2, 0], [1, 0], [3, 0]]], dtype=float)
    sorted_ = np.array([[[0, 0], [1, 0], [10, 0], [11, 0]]], dtype=float)
    m = metrics.evaluate(np.concatenate([mixed, sorted_]), scenario)
    np.testing.assert_array_equal(m["success"], [True, False])


def test_3d_intersection_volume_matches_halfspace_intersection_on_random_hulls():
    from scipy.optimize import linprog
    from scipy.spatial import ConvexHull, HalfspaceIntersection

    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(40):
        a = ConvexHull(rng.normal(size=(7, 3)))
        b = ConvexHull(rng.normal(size=(7, 3)) + rng.uniform(-1.5, 1.5, 3))
        hs = np.vstack([a.equations, b.equations])
        lp = linprog(
            [0, 0, 0, -1],
            A_ub=np.hstack([hs[:, :3], np.ones((len(hs), 1))]),
            b_ub=-hs[:, 3],
            bounds=[(None, None)] * 3 + [(0, None)],
        )
        expected = 0.0
        if lp.status == 0 and lp.x[3] > 1e-6:
            expected = ConvexHull(HalfspaceIntersection(hs, lp.x[:3]).intersections).volume
            checked += 1
        assert metrics.intersection_volume(a, b) == pytest.approx(expected, abs=1e-9)
    assert checked >= 10  # the draw must exercise real overlaps
