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
#: Up to this many neighbour slots are selected by repeated minima, more by a stable sort ...
SELECT_MAX = 8
#: ... when there are at least this many rows (observers in all worlds); fewer sort faster.
SELECT_MIN_ROWS = 64


def center_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Centre distances (m) from points ``a`` (..., n, 2) to points ``b`` (..., E, 2): (..., n, E).

    ``sqrt(dx*dx + dy*dy)`` with separate multiplications and one addition, so a distance has the
    same bits whatever the shape of the batch it is computed in (sensing and contacts use it).
    """
    dx = b[..., None, :, 0] - a[..., :, None, 0]
    dy = b[..., None, :, 1] - a[..., :, None, 1]
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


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
        index, dist = nearest_neighbors_batched(positions[None], observers, k, radius, method="brute")
        return index[0], dist[0]
    if method == "kdtree":
        tree = cKDTree(positions)
        # one entity beyond the k_eff + self needed, to see ties at the cut
        queried = min(k_eff + 2, n_entities)
        dk, order = tree.query(positions[:observers], k=queried)
        dk = np.atleast_2d(dk)
        order = np.atleast_2d(order)
        # drop each observer itself (normally column 0, but coincident points may reorder)
        is_self = order == np.arange(observers)[:, None]
        keep = ~is_self
        # rows where self was not found (many coincident points): drop the last
        no_self = ~is_self.any(axis=1)
        keep[no_self, -1] = False
        order = order[keep].reshape(observers, queried - 1)
        dk = dk[keep].reshape(observers, queried - 1)
        # a tie at the cut: which of the tied entities the tree returned is arbitrary, so those
        # rows are decided by brute force (the documented tie-break: the lower index)
        tied = dk[:, k_eff - 1] == dk[:, k_eff] if queried - 1 > k_eff else np.zeros(observers, bool)
        order, dk = order[:, :k_eff], dk[:, :k_eff]
        # enforce the tie-break (distance, then index) within the k_eff; the tree sorts by
        # distance, so only rows with equal distances can be out of order
        if k_eff > 1 and (dk[:, 1:] == dk[:, :-1]).any():
            resort = _lexsort_rows(dk, order)
            order = np.take_along_axis(order, resort, axis=1)
            dk = np.take_along_axis(dk, resort, axis=1)
        if tied.any():
            rows = np.flatnonzero(tied)
            d = center_distances(positions[rows], positions)
            d[np.arange(len(rows)), rows] = np.inf
            order[rows] = np.argsort(d, axis=1, kind="stable")[:, :k_eff]
            dk[rows] = np.take_along_axis(d, order[rows], axis=1)
    else:
        raise ValueError(f"method must be 'auto', 'brute' or 'kdtree', got {method!r}")
    return _pad_slots(order, dk, k, radius)


def nearest_neighbors_batched(
    positions: np.ndarray,
    observers: int,
    k: int,
    radius: float = np.inf,
    present: np.ndarray | None = None,
    method: str = "auto",
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`nearest_neighbors` in each of B worlds at once.

    Args:
        positions: (B, E, 2) entity positions per world (m); the first ``observers`` observe.
        present: optional (B, E) bool; absent entity slots are never anyone's neighbour.
        k, radius, method: as for :func:`nearest_neighbors` ("auto": brute force up to
            :data:`BRUTE_FORCE_MAX` entities, a KD-tree per world beyond).

    Returns:
        (index, distance), both (B, observers, k): entity slots within each world, sorted by
        distance (ties: lower slot first); empty slots -1 and +inf.
    """
    b, n_entities = positions.shape[:2]
    k_eff = min(k, n_entities - 1)
    if k_eff <= 0 or observers == 0:
        return np.full((b, observers, k), -1, dtype=np.intp), np.full((b, observers, k), np.inf)
    if method == "auto":
        method = "brute" if n_entities <= BRUTE_FORCE_MAX else "kdtree"
    if method == "kdtree":
        index = np.full((b, observers, k), -1, dtype=np.intp)
        dist = np.full((b, observers, k), np.inf)
        for w in range(b):
            slots = np.arange(n_entities) if present is None else np.flatnonzero(present[w])
            seen = slots[slots < observers]
            if len(seen) == 0:
                continue
            # the present observers come first among the present slots (observers are slots 0..)
            i, d = nearest_neighbors(positions[w, slots], len(seen), k, radius, method="kdtree")
            index[w, seen] = np.where(i >= 0, slots[np.maximum(i, 0)], -1)
            dist[w, seen] = d
        return index, dist
    if method != "brute":
        raise ValueError(f"method must be 'auto', 'brute' or 'kdtree', got {method!r}")
    return nearest_from_distances(observer_distances(positions, observers, present), k, radius)


def observer_distances(
    positions: np.ndarray, observers: int, present: np.ndarray | None = None
) -> np.ndarray:
    """(B, observers, E) centre distances from the first ``observers`` entity slots to every slot.

    An observer's distance to itself, and any distance to or from an absent slot, is +inf.
    """
    d = center_distances(positions[:, :observers], positions)
    rows = np.arange(observers)
    d[:, rows, rows] = np.inf
    if present is not None and not present.all():
        d[~np.broadcast_to(present[:, None, :], d.shape)] = np.inf
        d[~present[:, :observers]] = np.inf  # an absent observer sees no one
    return d


def nearest_from_distances(d: np.ndarray, k: int, radius: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(index, distance), (B, n, k): the ``k`` smallest of (B, n, E) distances ``d`` per row, ties
    to the lower slot, slots beyond ``radius`` (or at +inf) empty (-1, +inf)."""
    k_eff = min(k, d.shape[-1] - 1)
    if k_eff <= 0:
        return np.full((*d.shape[:-1], k), -1, dtype=np.intp), np.full((*d.shape[:-1], k), np.inf)
    rows = d.size // d.shape[-1]
    if k_eff > SELECT_MAX or rows < SELECT_MIN_ROWS or np.isnan(d).any():
        # stable sort on (distance, index): argsort with kind="stable" keeps index order on ties
        order = np.argsort(d, axis=-1, kind="stable")[..., :k_eff]
        dk = np.take_along_axis(d, order, axis=-1)
        return _pad_slots(order, dk, k, radius)
    # k_eff rounds of "take the first minimum of each row, then strike it out": the same slots
    # and ties as the stable sort, up to slots at +inf, which _pad_slots empties either way
    e = d.shape[-1]
    work = d.reshape(-1, e).copy()
    flat = work.reshape(-1)
    first = np.arange(work.shape[0]) * e
    order = np.empty((work.shape[0], k_eff), dtype=np.intp)
    dk = np.empty((work.shape[0], k_eff))
    for j in range(k_eff):
        i = work.argmin(axis=1)
        order[:, j] = i
        at = first + i
        dk[:, j] = flat.take(at)
        flat[at] = np.inf
    lead = d.shape[:-1]
    return _pad_slots(order.reshape(*lead, k_eff), dk.reshape(*lead, k_eff), k, radius)


def _pad_slots(order: np.ndarray, dk: np.ndarray, k: int, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(index, distance) with slots beyond ``radius`` (or at +inf) emptied and padded to ``k`` columns."""
    within = (dk <= radius) & (dk < np.inf)
    index = np.where(within, order, -1).astype(np.intp, copy=False)
    dist = np.where(within, dk, np.inf)
    k_eff = order.shape[-1]
    if k_eff == k:
        return index, dist
    pad = [(0, 0)] * (order.ndim - 1) + [(0, k - k_eff)]
    return np.pad(index, pad, constant_values=-1), np.pad(dist, pad, constant_values=np.inf)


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
