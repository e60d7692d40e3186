"""What an agent measures and observes, for B worlds at once (the env passes B = 1).

The layout of an observation is the table in :mod:`vo_env.env`: 11 own features, then 6 per
neighbour slot. Both environments build it here, from the same noise draws in the same order.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from vo_env.noise import NoiseSpec, correlate

SELF_FEATURES = 11
NEIGHBOR_FEATURES = 6


def observation_size(n_neighbors: int) -> int:
    """Length of one observation with ``n_neighbors`` neighbour slots."""
    return SELF_FEATURES + NEIGHBOR_FEATURES * n_neighbors


class Measurements(NamedTuple):
    """One step's measurements in B worlds of N observers with K neighbour slots.

    Attributes:
        own: (B, N, 4) measured own states [p, v] (m, m/s).
        states: (B, N, K, 4) measured neighbour states (garbage in empty slots).
        valid: (B, N, K) bool, slots that hold a neighbour (the valid ones come first).
        safe_index: (B, N, K) neighbour entity slots, 0 where empty.
        radii: (B, N, K) neighbour radii (m), 0 in empty slots.
    """

    own: np.ndarray
    states: np.ndarray
    valid: np.ndarray
    safe_index: np.ndarray
    radii: np.ndarray


def measure(
    rng: np.random.Generator,
    noise: NoiseSpec,
    factors_t: tuple[np.ndarray, np.ndarray],
    agents: np.ndarray,
    entities: np.ndarray,
    radii: np.ndarray,
    index: np.ndarray,
) -> Measurements:
    """Noisy measurements of the neighbours in ``index`` and of each agent's own state.

    Args:
        rng: the environment's generator. Every slot gets a draw, in range or not, so the stream
            does not depend on who is in range: first (B, N, K, 4) for neighbours, then (B, N, 4).
        noise: the world's noise (its truncation applies to the draws).
        factors_t: transposed factors (L_M^T, L_S^T) of the measurement and own covariances.
        agents: (B, N, 4) true agent states; entities: (B, E, 4) true states of all entity
            slots; radii: (B, E) m; index: (B, N, K) neighbour slots, -1 for empty.
    """
    b, n, k = index.shape
    e = entities.shape[1]
    valid = index >= 0
    safe = np.where(valid, index, 0)
    flat = (safe + (np.arange(b) * e)[:, None, None]).reshape(-1)  # slots in the (B * E) rows
    z = noise.standard_normal(rng, (b, n, k, 4))
    states = np.take(entities.reshape(b * e, 4), flat, axis=0)
    states += correlate(z.reshape(-1, 4), factors_t[0], overwrite=True)
    own = agents + correlate(noise.standard_normal(rng, (b, n, 4)), factors_t[1], overwrite=True)
    nb_radii = np.where(valid, np.take(radii.reshape(-1), flat).reshape(b, n, k), 0.0)
    return Measurements(own, states.reshape(b, n, k, 4), valid, safe, nb_radii)


def build_observations(
    meas: Measurements,
    goals: np.ndarray,
    reference_now: np.ndarray,
    agent_radii: np.ndarray,
    n_neighbors: int,
) -> np.ndarray:
    """(B, N, 11 + 6 K) float32 observations; K = ``n_neighbors`` <= the measured slots.

    Args:
        goals: (B, N, 2) m; reference_now: (B, N, 4) the reference state at this step;
        agent_radii: (B, N) m.
    """
    own = meas.own
    b, n = own.shape[:2]
    k = n_neighbors
    obs = np.empty((b, n, observation_size(k)), dtype=np.float32)
    # differences are taken in float64 and rounded once into the float32 output (``out=``)
    pos = own[..., :2]
    obs[..., 0:4] = own
    np.subtract(goals, pos, out=obs[..., 4:6], casting="same_kind")
    np.subtract(reference_now[..., :2], pos, out=obs[..., 6:8], casting="same_kind")
    obs[..., 8:10] = reference_now[..., 2:]
    obs[..., 10] = agent_radii
    if k:
        nb = obs[..., SELF_FEATURES:].reshape(b, n, k, NEIGHBOR_FEATURES)  # a view into obs
        np.subtract(meas.states[..., :k, :], own[..., None, :], out=nb[..., 0:4], casting="same_kind")
        np.copyto(nb[..., 0:4], 0.0, where=~meas.valid[..., :k, None])
        nb[..., 4] = meas.radii[..., :k]
        nb[..., 5] = meas.valid[..., :k]
    return obs
