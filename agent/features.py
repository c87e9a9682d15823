"""Local features x_i (SPEC d) and the delayed aggregation sequence z_i (SPEC e).

One implementation serves both sides. The onboard agent computes its own x_i and z_i from the
peers it heard (`robot_features`, `robot_blocks`). The trainer and the in-process simulator
compute every robot of a batch at once (`batch_features`, `batch_blocks`). Both reduce to the
same pair weights (`pair_weights`), and a test proves they agree.

Feature layout (version FEATURE_VERSION), seven blocks of D values, F = 7·D, sums over
neighbours j with ‖r_ij‖ < R, r_ij = r_i − r_j:
  f1 Σ (v_i − v_j)   f2 Σ r_ij   f3 Σ d_ij r_ij/‖r_ij‖³   f4 Σ r_ij/‖r_ij‖²
  f5 Σ d_ij r_ij/‖r_ij‖   f6 v_i   f7 1{‖r_g − r_i‖ ≤ R}(r_g − r_i)  (zero without a goal)
Blocks: z^(0)(t) = x(t), z^(k)(t) = Σ_{j∈N_i(t)} z_j^(k−1)(t−1), k = 1..K; before t = 0 they are 0.
With the exchange mode "mean" the relayed sum is divided by the robot's own neighbour count
(still local), so the blocks keep their range when the degree grows; "sum" is the paper's.
"""

from __future__ import annotations

import numpy as np

FEATURE_VERSION = "zenswarm-features-v1"
N_BLOCKS_X = 7  # feature blocks of D values each
OWN_VELOCITY_BLOCK = 5  # f6 = v_i, the sixth block of x_i
DEFAULT_EXCHANGES = 3  # K: z has K + 1 blocks
EXCHANGE_MODES = ("sum", "mean")


def own_velocity(dim: int) -> slice:
    """Where v_i (f6) sits in x_i, and so in z_i, whose first block is x_i."""
    return slice(OWN_VELOCITY_BLOCK * dim, (OWN_VELOCITY_BLOCK + 1) * dim)


def n_features(dim: int) -> int:
    """F, the length of x_i."""
    return N_BLOCKS_X * dim


def pair_weights(
    dist2: np.ndarray, d: np.ndarray, radius_m: float, out: np.ndarray | None = None
) -> np.ndarray:
    """Scalar weights w with f_b = Σ_j w_b,ij · (x_i − x_j) for the blocks f1..f5.

    dist2, d: (..., M) squared distances [m²] and desired distances [m]. A pair is a neighbour
    when 0 < ‖r_ij‖ < R. Returns (4, ..., M), into `out` when given: the neighbour mask as 0/1
    (the weight of f1 and f2), and d/r³, 1/r², d/r on neighbours (0 elsewhere).
    """
    w = np.empty((4, *dist2.shape)) if out is None else out
    near, w3, w4, w5 = w
    mask = dist2 < radius_m * radius_m
    mask &= dist2 > 0.0  # not the robot itself
    near[...] = mask
    # 1/r on neighbours, 0 elsewhere: dist2 + (1 − near) is ≥ 1 off the neighbours, never 0.
    np.subtract(1.0, near, out=w5)
    w5 += dist2
    np.sqrt(w5, out=w5)
    np.divide(near, w5, out=w5)  # 1/r
    np.multiply(w5, w5, out=w4)  # 1/r²
    w5 *= d  # d/r
    np.multiply(w5, w4, out=w3)  # d/r³
    return w


def _goal_block(goal_offset: np.ndarray | None, radius_m: float, shape: tuple) -> np.ndarray:
    if goal_offset is None:
        return np.zeros(shape)
    seen = np.linalg.norm(goal_offset, axis=-1, keepdims=True) <= radius_m
    return np.where(seen, goal_offset, 0.0)


def robot_features(
    own_vel: np.ndarray,
    rel_pos: np.ndarray,
    rel_vel: np.ndarray,
    d: np.ndarray,
    radius_m: float,
    goal_offset: np.ndarray | None = None,
) -> np.ndarray:
    """x_i of one robot from what it knows: its velocity and its peers' relative states.

    own_vel: (D,) v_i; rel_pos: (M, D) r_i − r_j; rel_vel: (M, D) v_i − v_j; d: (M,) d_ij;
    goal_offset: (D,) r_g − r_i or None. Peers at or beyond radius_m are ignored. Returns (F,).
    """
    near, w3, w4, w5 = pair_weights(np.einsum("md,md->m", rel_pos, rel_pos), d, radius_m)
    sums = [near @ rel_vel, near @ rel_pos, w3 @ rel_pos, w4 @ rel_pos, w5 @ rel_pos]
    goal = _goal_block(goal_offset, radius_m, own_vel.shape)
    return np.concatenate([*sums, own_vel, goal])


def robot_blocks(x: np.ndarray, peer_blocks: np.ndarray, exchange: str = "sum") -> np.ndarray:
    """z_i(t) of one robot: its x_i(t) and the sum (or mean) of its neighbours' previous blocks.

    x: (F,); peer_blocks: (M, K, F) the z_j^(0..K−1)(t−1) its in-range peers sent at tick t.
    Returns (K + 1, F).
    """
    relayed = peer_blocks.sum(axis=0)
    if exchange == "mean":
        relayed /= max(1, len(peer_blocks))
    return np.concatenate([x[None], relayed])


# Trials are processed in chunks of about this many robot pairs so that the (b, N, N) weight
# arrays stay in cache (as in sim.controllers).
PAIRS_PER_CHUNK = 50000


def squared_distances(
    pos: np.ndarray, out: np.ndarray | None = None, scratch: np.ndarray | None = None
) -> np.ndarray:
    """‖r_i − r_j‖² for (B, N, D) positions -> (B, N, N), one coordinate at a time."""
    b, n, dim = pos.shape
    dist2 = np.empty((b, n, n)) if out is None else out
    diff = np.empty((b, n, n)) if scratch is None else scratch
    for k in range(dim):
        col = pos[:, :, k]
        target = dist2 if k == 0 else diff
        np.subtract(col[:, :, None], col[:, None, :], out=target)
        target *= target
        if k:
            dist2 += diff
    return dist2


class BatchFeatures:
    """x for every robot of every trial of batches of one shape, with reused scratch.

    The pair arithmetic runs on chunks of trials that stay in cache, and every buffer lives as
    long as this object: fresh arrays page-fault on every call (glibc trims them), which made the
    first version twice as slow. The arrays returned are this object's own and are overwritten
    by the next call.
    """

    def __init__(self, b: int, n: int, dim: int, dtype=np.float64) -> None:
        self.shape, self.dtype = (b, n, dim), np.dtype(dtype)
        self.chunk = min(b, max(1, PAIRS_PER_CHUNK // (n * n)))
        self.x = np.empty((b, n, n_features(dim)), dtype)
        self.adjacency = np.empty((b, n, n), dtype)
        self.degree = np.empty((b, n), dtype)
        self._dist2 = np.empty((self.chunk, n, n), dtype)
        self._w = np.empty((4, self.chunk, n, n), dtype)
        self._vp1 = np.ones((self.chunk, n, 2 * dim + 1), dtype)  # [v | r | 1]
        self._p1 = np.ones((self.chunk, n, dim + 1), dtype)  # [r | 1]
        self._y = np.empty((self.chunk, n, 2 * dim + 1), dtype)
        self._d: tuple[np.ndarray, np.ndarray] | None = None  # d_matrix, and in this dtype

    def __call__(
        self,
        pos: np.ndarray,
        vel: np.ndarray,
        d_matrix: np.ndarray,
        radius_m: float,
        goal: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """pos, vel (B, N, D), d_matrix (N, N), goal (D,) or (B, D) or None. Returns x (B, N, F),
        the adjacency S (B, N, N) used (0/1) and the neighbour counts (B, N)."""
        if pos.shape != self.shape:
            raise ValueError(f"BatchFeatures made for {self.shape}, given {pos.shape}")
        b, _, dim = pos.shape
        x = self.x
        pos = pos.astype(self.dtype, copy=False)
        vel = vel.astype(self.dtype, copy=False)
        if self._d is None or self._d[0] is not d_matrix:
            self._d = (d_matrix, np.asarray(d_matrix, self.dtype))
        d_matrix = self._d[1]
        for s in range(0, b, self.chunk):
            p, v = pos[s : s + self.chunk], vel[s : s + self.chunk]
            m = len(p)
            dist2 = squared_distances(p, self._dist2[:m], scratch=self._w[0, :m])
            w = self._w[:, :m]
            pair_weights(dist2, d_matrix, radius_m, w)
            near, w3, w4, w5 = w
            self.adjacency[s : s + m] = near
            # Σ_j w_ij (x_i − x_j) = (Σ_j w_ij)·x_i − (W x)_i for each block. A column of ones
            # makes one product give both W x and the row sums Σ_j w_ij. f1 and f2 share the
            # mask, so they go through one product over [v | r | 1].
            vp1, p1, y = self._vp1[:m], self._p1[:m], self._y[:m]
            vp1[..., :dim], vp1[..., dim : 2 * dim], p1[..., :dim] = v, p, p
            np.matmul(near, vp1, out=y)
            self.degree[s : s + m] = y[..., -1]
            x[s : s + m, :, : 2 * dim] = y[..., -1:] * vp1[..., :-1] - y[..., :-1]
            yp = y[..., : dim + 1]
            for block, wb in ((2, w3), (3, w4), (4, w5)):
                np.matmul(wb, p1, out=yp)
                x[s : s + m, :, block * dim : (block + 1) * dim] = yp[..., -1:] * p - yp[..., :-1]
        x[..., 5 * dim : 6 * dim] = vel
        offset = None
        if goal is not None:
            g = np.asarray(goal, dtype=float)
            offset = (g[:, None, :] if g.ndim == 2 else g) - pos
        x[..., 6 * dim :] = _goal_block(offset, radius_m, vel.shape)
        return x, self.adjacency, self.degree


def batch_features(
    pos: np.ndarray,
    vel: np.ndarray,
    d_matrix: np.ndarray,
    radius_m: float,
    goal: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """x for every robot of every trial: pos, vel (B, N, D), d_matrix (N, N), goal (D,) or
    (B, D) or None. Returns x (B, N, F) and the adjacency S (B, N, N) used (0/1)."""
    x, adjacency, _ = BatchFeatures(*pos.shape)(pos, vel, d_matrix, radius_m, goal)
    return x, adjacency


def batch_blocks(
    x: np.ndarray, adjacency: np.ndarray, prev_blocks: np.ndarray, exchange: str = "sum"
) -> np.ndarray:
    """z(t) of every robot from x (B, N, F), S(t) (B, N, N) and z(t−1) (B, N, K+1, F)."""
    b, n, k1, f = prev_blocks.shape
    relayed = adjacency @ prev_blocks[:, :, :-1, :].reshape(b, n, (k1 - 1) * f)
    if exchange == "mean":
        relayed /= np.maximum(adjacency.sum(axis=2, keepdims=True), 1.0)
    return np.concatenate([x[:, :, None, :], relayed.reshape(b, n, k1 - 1, f)], axis=2)


# Group relay (optional, manifest flag `group_relay`). Every robot relays, for every group g, a
# degree-mean diffusion of [position, 1] over the robots of group g:
#   G^(0)_i = onehot(g_i) ⊗ [r_i, 1],   G^(k)_i(t) = mean_{j∈N_i(t)} G^(k−1)_j(t−1),  k = 1..K.
# G^(k)_i[g] is then the share w of group g among the robots k hops away (weighted as a random walk
# weighs them) and w times their mean position c. The policy reads its own group's channel and
# the sum of the others as w·(c − r_i) and w: where its own group's mass lies, even when no
# group-mate is in range, which the relayed blocks z cannot tell (they are weighted by each
# relaying robot's own d_ij). Still one hop per step and local; the inputs do not depend on W.


def n_group_inputs(dim: int, exchanges: int) -> int:
    """Extra policy inputs of the group relay: per hop, own and others' w·(c − r_i) and w."""
    return exchanges * 2 * (dim + 1)


def own_group_block(pos: np.ndarray, group: np.ndarray, n_groups: int) -> np.ndarray:
    """G^(0): (..., D) positions and (...,) groups -> (..., W, D + 1)."""
    if np.ndim(group) == 0:  # one robot: the same block without broadcasting machinery
        block = np.zeros((n_groups, pos.shape[-1] + 1))
        block[int(group), :-1] = pos
        block[int(group), -1] = 1.0
        return block
    onehot = np.eye(n_groups)[group]  # (..., W)
    mass = np.concatenate([pos, np.ones(pos.shape[:-1] + (1,))], axis=-1)  # (..., D+1)
    return onehot[..., :, None] * mass[..., None, :]


def group_inputs(blocks: np.ndarray, pos: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Policy inputs from the relayed group blocks G^(1..K) of each robot.

    blocks: (..., K + 1, W, D + 1); pos: (..., D); group: (...,). Returns (..., K·2(D+1)).
    """
    relayed = blocks[..., 1:, :, :]  # (..., K, W, D+1)
    if np.ndim(group) == 0:  # one robot
        own = relayed[:, int(group), :]
    else:
        index = np.broadcast_to(
            np.asarray(group)[..., None, None, None], relayed.shape[:-2] + (1, 1)
        )
        own = np.take_along_axis(relayed, index, axis=-2)[..., 0, :]  # (..., K, D+1)
    # A plain loop of adds: numpy's reduction over this small middle axis is 4× slower.
    others = sum(relayed[..., g, :] for g in range(relayed.shape[-2])) - own
    out = []
    for part in (own, others):
        w = part[..., -1:]
        out += [part[..., :-1] - w * pos[..., None, :], w]
    return np.concatenate(out, axis=-1).reshape(pos.shape[:-1] + (-1,))


def robot_group_blocks(
    pos: np.ndarray, group: int, n_groups: int, peer_blocks: np.ndarray
) -> np.ndarray:
    """G_i(t) of one robot: pos (D,), its group, the peers' G^(0..K−1)(t−1) (M, K, W, D+1)."""
    relayed = peer_blocks.sum(axis=0) / max(1, len(peer_blocks))
    return np.concatenate([own_group_block(pos, np.asarray(group), n_groups)[None], relayed])


def batch_group_blocks(
    pos: np.ndarray, groups: np.ndarray, n_groups: int, adjacency: np.ndarray, prev: np.ndarray
) -> np.ndarray:
    """G(t) of every robot from pos (B, N, D), groups (N,), S(t) (B, N, N) and
    G(t−1) (B, N, K+1, W, D+1)."""
    b, n, k1, w, c = prev.shape
    relayed = adjacency @ prev[:, :, :-1].reshape(b, n, (k1 - 1) * w * c)
    relayed /= np.maximum(adjacency.sum(axis=2, keepdims=True), 1.0)
    own = own_group_block(pos, np.broadcast_to(groups, (b, n)), n_groups)
    return np.concatenate([own[:, :, None], relayed.reshape(b, n, k1 - 1, w, c)], axis=2)
