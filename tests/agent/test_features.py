"""Features and delayed aggregation: hand-computed values, one robot vs the batch, and the
recursion against an explicit product of adjacency matrices."""

import numpy as np
import pytest

from agent import features as feat


def test_features_of_one_robot_match_hand_computation():
    # Robot i at the origin with velocity (1, 0); peers at (3, 0) [same group, d = 3] and
    # (0, 4) [other group, d = 5], both at rest; one more peer out of range (R = 6).
    rel_pos = -np.array([[3.0, 0.0], [0.0, 4.0], [10.0, 0.0]])  # r_i − r_j
    own_vel = np.array([1.0, 0.0])
    rel_vel = own_vel - np.zeros((3, 2))
    d = np.array([3.0, 5.0, 3.0])
    goal_offset = np.array([2.0, 2.0])
    x = feat.robot_features(own_vel, rel_pos, rel_vel, d, radius_m=6.0, goal_offset=goal_offset)
    a, b = np.array([-3.0, 0.0]), np.array([0.0, -4.0])
    expected = np.concatenate(
        [
            [2.0, 0.0],  # f1 Σ (v_i − v_j): two neighbours
            a + b,  # f2 Σ r_ij
            3 * a / 27 + 5 * b / 64,  # f3 Σ d r/‖r‖³
            a / 9 + b / 16,  # f4 Σ r/‖r‖²
            3 * a / 3 + 5 * b / 4,  # f5 Σ d r/‖r‖
            own_vel,  # f6
            goal_offset,  # f7: ‖(2, 2)‖ ≤ 6
        ]
    )
    np.testing.assert_allclose(x, expected)
    far_goal = feat.robot_features(
        own_vel, rel_pos, rel_vel, d, 6.0, goal_offset=np.array([9.0, 0])
    )
    np.testing.assert_array_equal(far_goal[-2:], [0.0, 0.0])


def batch_case(b=3, n=9, dim=2, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-6, 6, size=(b, n, dim))
    vel = rng.normal(size=(b, n, dim))
    groups = np.arange(n) * 3 // n
    d = np.where(groups[:, None] == groups[None, :], 3.0, 5.0)
    return pos, vel, d


@pytest.mark.parametrize("exchange", ["sum", "mean"])
@pytest.mark.parametrize("dim", [2, 3])
def test_one_robot_and_the_batch_give_the_same_features_and_blocks(dim, exchange):
    pos, vel, d = batch_case(dim=dim)
    goal = np.full(dim, 0.5)
    radius, k1 = 6.0, 4
    b, n = pos.shape[:2]
    blocks = np.zeros((b, n, k1, feat.n_features(dim)))
    for _ in range(5):  # several steps so every block is non-trivial
        pos = pos + 0.3 * vel
        x, adj = feat.batch_features(pos, vel, d, radius, goal)
        new = feat.batch_blocks(x, adj, blocks, exchange)
        for t in range(b):
            for i in range(n):
                peers = [j for j in range(n) if j != i]
                xi = feat.robot_features(
                    vel[t, i],
                    pos[t, i] - pos[t, peers],
                    vel[t, i] - vel[t, peers],
                    d[i, peers],
                    radius,
                    goal - pos[t, i],
                )
                np.testing.assert_allclose(xi, x[t, i], rtol=1e-12, atol=1e-12)
                heard = [j for j in peers if np.linalg.norm(pos[t, i] - pos[t, j]) < radius]
                zi = feat.robot_blocks(xi, blocks[t, heard, :-1], exchange)
                np.testing.assert_allclose(zi, new[t, i], rtol=1e-12, atol=1e-12)
        blocks = new


def test_aggregation_recursion_equals_product_of_adjacency_matrices():
    rng = np.random.default_rng(2)
    n, f, k1, steps = 6, 4, 4, 7
    xs = [rng.normal(size=(1, n, f)) for _ in range(steps)]
    ss = [(rng.random((n, n)) < 0.5).astype(float) for _ in range(steps)]
    ss = [np.triu(s, 1) + np.triu(s, 1).T for s in ss]  # symmetric, no self-loops
    blocks = np.zeros((1, n, k1, f))
    for t in range(steps):
        blocks = feat.batch_blocks(xs[t], ss[t][None], blocks)
    t = steps - 1
    for k in range(k1):  # z^(k)(t) = S(t) S(t−1) ⋯ S(t−k+1) X(t−k)
        prod = np.eye(n)
        for j in range(k):
            prod = prod @ ss[t - j]
        np.testing.assert_allclose(blocks[0, :, k], prod @ xs[t - k][0], rtol=1e-12)


def test_blocks_before_the_start_are_zero():
    pos, vel, d = batch_case()
    x, adj = feat.batch_features(pos, vel, d, 6.0)
    z = feat.batch_blocks(x, adj, np.zeros(x.shape[:2] + (4, x.shape[2])))
    np.testing.assert_array_equal(z[:, :, 1:], 0.0)
    np.testing.assert_array_equal(z[:, :, 0], x)


def test_group_relay_of_one_robot_matches_the_batch():
    pos, _, _ = batch_case(b=2, n=9)
    groups = np.arange(9) * 3 // 9
    radius, k1, w = 6.0, 4, 3
    prev = np.zeros((2, 9, k1, w, 3))
    for _ in range(4):
        pos = pos + 0.2
        _, adj = feat.batch_features(pos, np.zeros_like(pos), np.ones((9, 9)), radius)
        new = feat.batch_group_blocks(pos, groups, w, adj, prev)
        inputs = feat.group_inputs(new, pos, np.broadcast_to(groups, (2, 9)))
        for t in range(2):
            for i in range(9):
                heard = [j for j in range(9) if adj[t, i, j]]
                gi = feat.robot_group_blocks(pos[t, i], groups[i], w, prev[t, heard, :-1])
                np.testing.assert_allclose(gi, new[t, i], rtol=1e-12, atol=1e-12)
                np.testing.assert_allclose(
                    feat.group_inputs(gi, pos[t, i], np.asarray(groups[i])), inputs[t, i]
                )
        prev = new


def test_group_relay_tells_a_stranded_robot_where_its_group_is():
    # Robot 0 (group 0) hears only robot 1 (group 1); robot 1 also hears robots 2, 3 (group 0),
    # which robot 0 cannot hear. Hop k arrives at t = k: after three steps (t = 0, 1, 2) robot
    # 0's own-group channel at hop 2 points at them.
    pos = np.array([[[0.0, 0.0], [5.0, 0.0], [10.0, 1.0], [10.0, -1.0]]])
    groups = np.array([0, 1, 0, 0])
    _, adj = feat.batch_features(pos, np.zeros_like(pos), np.ones((4, 4)), 6.0)
    assert adj[0, 0].tolist() == [0, 1, 0, 0]
    blocks = np.zeros((1, 4, 4, 2, 3))
    for _ in range(3):
        blocks = feat.batch_group_blocks(pos, groups, 2, adj, blocks)
    x = feat.group_inputs(blocks, pos, groups[None])[0, 0].reshape(3, 2, 3)  # (k, own/other, ·)
    own_k2 = x[1, 0]  # hop 2, own group: [w·(c − r_i), w]
    # Two-hop walks from robot 0 end on robot 1's neighbours {0, 2, 3}, all of group 0 (the walk
    # 0 → 1 → 0 returns): w = 1 and c = (0 + 10 + 10)/3 along x.
    np.testing.assert_allclose(own_k2, [20.0 / 3.0, 0.0, 1.0])
    np.testing.assert_allclose(x[0, 0], 0.0)  # none of its group one hop away
