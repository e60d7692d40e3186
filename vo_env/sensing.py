"""Who sees whom: K-nearest-neighbour selection within a sensing radius, and noisy measurements.

Neighbour selection never grows quadratically for large teams: a brute-force partial sort is
used for small teams (where it is faster) and ``scipy.spatial.cKDTree`` beyond that. Both
return the same neighbours (tested).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Teams up to this many entities use the brute-force path.
BRUTE_FORCE_MAX = 64


def nearest_neighbors(
    positions: np.ndarray,
    observers: int,
    k: int,
    radius: float = np.inf,
    method: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest other entities of each of the first ``observers`` entities.

    Args:
        positions: (E, 2) positions of all entities (m); the first ``observers`` are the observers.
        k: neighbour slots per observer.
        radius: only entities with centre distance <= radius count (m).
        method: "auto", "brute" or "kdtree".

    Returns:
        (index, distance), both (observers, k), sorted by distance. Empty slots have index -1 and
        distance +inf. Ties are broken by the lower entity index.
    """
    n_entities = len(positions)
    k_eff = min(k, n_entities - 1)
    if k_eff <= 0 or observers == 0:
        return np.full((observers, k), -1, dtype=np.intp), np.full((observers, k), np.inf)
    if method == "auto":
        method = "brute" if n_entities <= BRUTE_FORCE_MAX else "kdtree"
    if method == "brute":
        diff = positions[None, :, :] - positions[:observers, None, :]
        d = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        rows = np.arange(observers)
        d[rows, rows] = np.inf
        # stable sort on (distance, index): argsort with kind="stable" keeps index order on ties
        order = np.argsort(d, axis=1, kind="stable")[:, :k_eff]
        dk = d[rows[:, None], order]  # = take_along_axis(d, order, axis=1)
    elif method == "kdtree":
        tree = cKDTree(positions)
        dk, order = tree.query(positions[:observers], k=k_eff + 1)
        dk = np.atleast_2d(dk)
        order = np.atleast_2d(order)
        # drop each observer itself (normally column 0, but coincident points may reorder)
        is_self = order == np.arange(observers)[:, None]
        keep = ~is_self
        # rows where self was not found among k_eff+1 (many coincident points): drop the last
        no_self = ~is_self.any(axis=1)
        keep[no_self, -1] = False
        order = order[keep].reshape(observers, k_eff)
        dk = dk[keep].reshape(observers, k_eff)
        # enforce the documented tie-break (distance, then index); the tree sorts by distance, so
        # only rows with equal distances can be out of order
        if k_eff > 1 and (dk[:, 1:] == dk[:, :-1]).any():
            resort = _lexsort_rows(dk, order)
            order = np.take_along_axis(order, resort, axis=1)
            dk = np.take_along_axis(dk, resort, axis=1)
    else:
        raise ValueError(f"method must be 'auto', 'brute' or 'kdtree', got {method!r}")
    within = dk <= radius
    if k_eff == k:
        return np.where(within, order, -1).astype(np.intp, copy=False), np.where(within, dk, np.inf)
    index = np.full((observers, k), -1, dtype=np.intp)
    dist = np.full((observers, k), np.inf)
    index[:, :k_eff] = np.where(within, order, -1)
    dist[:, :k_eff] = np.where(within, dk, np.inf)
    return index, dist


def _lexsort_rows(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Per-row argsort by (primary, secondary)."""
    idx = np.argsort(secondary, axis=1, kind="stable")
    p = np.take_along_axis(primary, idx, axis=1)
    idx2 = np.argsort(p, axis=1, kind="stable")
    return np.take_along_axis(idx, idx2, axis=1)


def nearest_distance(positions: np.ndarray, observers: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre distance (observers,) from each observer to its nearest other entity, and its index."""
    index, dist = nearest_neighbors(positions, observers, 1)
    return dist[:, 0], index[:, 0]
