"""The paper's metrics (SPEC g) and zenswarm's success test, vectorized over trials.

All functions take positions of shape (B, N, D) and the group index of each robot, shape (N,),
and return one value per trial, shape (B,).
"""

from __future__ import annotations

from itertools import combinations

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError

from sim.scenario import Scenario, Task

SEGREGATION_OVERLAP_TOL = 1e-3  # M below this [m² in 2D, m³ in 3D] counts as no overlap
COMPONENT_LINK_FACTOR = 1.1  # same-group robots within 1.1·d_AA are linked


def distances(pos: np.ndarray) -> np.ndarray:
    """Pairwise distances [m], (B, N, D) -> (B, N, N)."""
    dist2 = np.zeros(pos.shape[:2] + pos.shape[1:2])
    for k in range(pos.shape[2]):  # per coordinate: no (B, N, N, D) temporary
        diff = pos[:, :, None, k] - pos[:, None, :, k]
        diff *= diff
        dist2 += diff
    return np.sqrt(dist2, out=dist2)


def _group_slices(groups: np.ndarray) -> list[np.ndarray]:
    return [np.flatnonzero(groups == g) for g in np.unique(groups)]


def hull_overlap_2d(pos: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """(A1) Σ over ordered group pairs of the convex-hull intersection area [m²], per trial.

    Groups with fewer than 3 points or collinear points have hulls of zero area and add nothing.
    """
    b = pos.shape[0]
    members = _group_slices(groups)
    n_groups = len(members)
    if n_groups < 2:
        return np.zeros(b)
    # One multipoint per (trial, group), built and hulled in shapely's C loops.
    coords, index = [], []
    for k, idx in enumerate(members):
        pts = pos[:, idx, :2].reshape(-1, 2)
        coords.append(pts)
        index.append(np.repeat(np.arange(b) * n_groups + k, len(idx)))
    order = np.argsort(np.concatenate(index), kind="stable")
    flat = np.concatenate(coords)[order]
    geom_index = np.concatenate(index)[order]
    hulls = shapely.convex_hull(shapely.multipoints(flat, indices=geom_index))
    hulls = hulls.reshape(b, n_groups)
    pairs = np.array(list(combinations(range(n_groups), 2)))
    area = shapely.area(shapely.intersection(hulls[:, pairs[:, 0]], hulls[:, pairs[:, 1]]))
    return 2.0 * area.sum(axis=1)  # ordered pairs count each unordered pair twice


def _hull_3d(points: np.ndarray) -> ConvexHull | None:
    if len(points) < 4:
        return None
    try:
        return ConvexHull(points)
    except QhullError:  # coplanar or collinear: zero volume
        return None


def _separated(a: ConvexHull, b: ConvexHull, tol: float = 1e-12) -> bool:
    """True if a facet plane of either hull has the whole other hull on its outer side."""
    for h, other in ((a, b), (b, a)):
        pts = other.points[other.vertices]
        side = pts @ h.equations[:, :-1].T + h.equations[:, -1]  # (n_pts, n_facets), ≤ 0 inside
        if np.any(side.min(axis=0) >= -tol):
            return True
    return False


def _inside(h: ConvexHull, pts: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Which points lie in the closed hull (facet equations n·x + c ≤ tol)."""
    return (pts @ h.equations[:, :-1].T + h.equations[:, -1]).max(axis=1) <= tol


def _edge_crossings(a: ConvexHull, b: ConvexHull) -> np.ndarray:
    """Points where the edges of hull a cross the boundary of hull b."""
    tri = a.simplices
    edges = np.unique(
        np.sort(np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [0, 2]]]), 1), axis=0
    )
    p, q = a.points[edges[:, 0]], a.points[edges[:, 1]]  # (E, 3)
    n, c = b.equations[:, :-1], b.equations[:, -1]  # (P, 3), (P,)
    sp, sq = p @ n.T + c, q @ n.T + c  # signed distances of the edge ends to each plane (E, P)
    crossing = (sp * sq) < 0
    e, f = np.nonzero(crossing)
    t = sp[e, f] / (sp[e, f] - sq[e, f])
    pts = p[e] + t[:, None] * (q[e] - p[e])
    return pts[_inside(b, pts)]


def intersection_volume(a: ConvexHull, b: ConvexHull) -> float:
    """Volume [m³] of the intersection of two 3D convex hulls (0 when they only touch).

    The intersection is convex; its vertices are the vertices of each hull inside the other and
    the points where the edges of each cross the other's boundary.
    """
    if _separated(a, b):
        return 0.0
    va, vb = a.points[a.vertices], b.points[b.vertices]
    pts = np.vstack(
        [va[_inside(b, va)], vb[_inside(a, vb)], _edge_crossings(a, b), _edge_crossings(b, a)]
    )
    if len(pts) < 4:
        return 0.0
    try:
        return float(ConvexHull(pts).volume)
    except QhullError:  # flat: the hulls only touch
        return 0.0


def hull_overlap_3d(pos: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """Σ over ordered group pairs of the true 3D hull-intersection volume [m³], per trial."""
    members = _group_slices(groups)
    out = np.zeros(pos.shape[0])
    for t in range(pos.shape[0]):
        hulls = [_hull_3d(pos[t, idx]) for idx in members]
        for a, b in combinations(hulls, 2):
            if a is not None and b is not None:
                out[t] += 2.0 * intersection_volume(a, b)
    return out


def connected_clusters(
    pos: np.ndarray, groups: np.ndarray, link_m: float, dist: np.ndarray | None = None
) -> np.ndarray:
    """Connected components of the graph linking same-group robots within link_m, per trial.

    dist: the (B, N, N) pairwise distances, when the caller already has them.
    """
    b, n, _ = pos.shape
    dist = distances(pos) if dist is None else dist
    same = groups[:, None] == groups[None, :]
    trial, i, j = np.nonzero((dist <= link_m) & same)
    # All trials as one block-diagonal graph: node t·N + i.
    graph = coo_matrix((np.ones(len(i), bool), (trial * n + i, trial * n + j)), (b * n, b * n))
    _, labels = connected_components(graph.tocsr(), directed=False)
    labels = labels.reshape(b, n)
    # Labels are handed out in node order and no component spans two trials, so every trial's
    # labels form one consecutive range.
    return labels.max(axis=1) - labels.min(axis=1) + 1


def greedy_clusters(pos: np.ndarray, groups: np.ndarray, tau_m: float) -> np.ndarray:
    """The paper's greedy chain count (SPEC g, NClusterMetric) with threshold tau_m, per trial.

    Per group, in index order: the nearest remaining robot to the most recently added member joins
    when closer than tau_m; otherwise the cluster closes and the first remaining robot starts one.
    """
    b = pos.shape[0]
    total = np.zeros(b, dtype=int)
    rows = np.arange(b)
    for idx in _group_slices(groups):
        p = pos[:, idx]  # (B, n, D)
        n = len(idx)
        remaining = np.ones((b, n), dtype=bool)
        remaining[:, 0] = False
        last = np.zeros(b, dtype=int)
        count = np.zeros(b, dtype=int)
        for _ in range(n - 1):  # every iteration removes exactly one robot from every trial
            d = np.linalg.norm(p - p[rows, last][:, None, :], axis=-1)
            d[~remaining] = np.inf
            nearest = d.argmin(axis=1)
            joins = d[rows, nearest] < tau_m
            first = remaining.argmax(axis=1)
            nxt = np.where(joins, nearest, first)
            count += ~joins
            remaining[rows, nxt] = False
            last = nxt
        total += count + 1  # close the final cluster
    return total


def average_distances(
    pos: np.ndarray, groups: np.ndarray, dist: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(A2)/(A3) mean distance over unique same-group pairs and over cross-group pairs [m].

    NaN where there is no such pair (one group, or one robot per group).
    """
    dist = distances(pos) if dist is None else dist
    same = groups[:, None] == groups[None, :]
    np.fill_diagonal(same, False)
    diff = groups[:, None] != groups[None, :]
    # Each unordered pair appears twice in the symmetric matrix, in numerator and denominator.
    with np.errstate(invalid="ignore", divide="ignore"):
        r_same = np.einsum("bij,ij->b", dist, same) / same.sum()
        r_diff = np.einsum("bij,ij->b", dist, diff) / diff.sum()
    return r_same, r_diff


METRIC_NAMES = (
    "intersection",  # ours: area [m²] in 2D, true hull-intersection volume [m³] in 3D
    "intersection_xy",  # the paper's: area of the x-y projection [m²] (equals the above in 2D)
    "components",  # ours: connected components, links ≤ 1.1·d_AA
    "clusters",  # the paper's greedy chain, τ = d_AA
    "r_avg_same",
    "r_avg_diff",
)


def evaluate(pos: np.ndarray, scenario: Scenario) -> dict[str, np.ndarray]:
    """Every metric of METRIC_NAMES plus `success`, each of shape (B,)."""
    groups = scenario.groups
    area_xy = hull_overlap_2d(pos, groups)
    overlap = area_xy if scenario.dim == 2 else hull_overlap_3d(pos, groups)
    dist = distances(pos)
    r_same, r_diff = average_distances(pos, groups, dist)
    link_m = COMPONENT_LINK_FACTOR * scenario.d_same_m
    out = {
        "intersection": overlap,
        "intersection_xy": area_xy,
        "components": connected_clusters(pos, groups, link_m, dist),
        "clusters": greedy_clusters(pos, groups, scenario.d_same_m),
        "r_avg_same": r_same,
        "r_avg_diff": r_diff,
    }
    out["success"] = success(out, scenario)
    return out


def success(metrics: dict[str, np.ndarray], scenario: Scenario) -> np.ndarray:
    """Segregation: W connected components and overlap < 1e-3; aggregation: r_avgAA > r_avgAB."""
    if scenario.task is Task.SEGREGATION:
        return (metrics["components"] == scenario.n_groups) & (
            metrics["intersection"] < SEGREGATION_OVERLAP_TOL
        )
    return metrics["r_avg_same"] > metrics["r_avg_diff"]
