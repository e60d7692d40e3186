"""Run evaluation episodes as Ray tasks (optional: ``pip install 'vo-env[ray]'``).

Each task builds its own environment and policy from the :class:`~baselines.lab.evaluation.EvalSpec`
and runs a chunk of episodes, so results equal the serial run's for the same seeds.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator

#: Seconds to wait for a TCP answer from ``--ray-address`` before giving up.
CONNECT_TIMEOUT = 10.0


def check_ray_address(address: str | None, timeout: float = CONNECT_TIMEOUT) -> None:
    """Raise ValueError unless something answers at ``address`` (``HOST:PORT`` or
    ``ray://HOST:PORT``) within ``timeout`` seconds; None, ``"auto"`` and ``"local"`` pass.

    Without it, ``ray.init`` retries a dead address for minutes.
    """
    if address is None or address in ("auto", "local"):
        return
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--ray-address {address!r}: expected HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        raise ValueError(
            f"--ray-address {address}: nothing answers at {host}:{port} within {timeout:g} s "
            f"({exc.strerror or exc}); is the cluster running (ray start --head)?"
        ) from None


def run_on_ray(spec, todo: list[tuple[int, int]], workers: int, address: str | None = None
               ) -> Iterator[tuple[int, dict]]:  # fmt: skip
    """Yield ``(episode index, row)`` as Ray tasks finish.

    Args:
        spec: what to run. todo: (episode index, seed) pairs.
        workers: number of concurrent tasks (CPUs requested from a local cluster).
        address: an existing cluster's address; default a local cluster started here.
    """
    try:
        import ray
    except ImportError:
        raise ValueError("--backend ray needs Ray: pip install 'vo-env[ray]'") from None
    started = False
    if not ray.is_initialized():
        check_ray_address(address)
        try:
            ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                     log_to_driver=False)  # fmt: skip
        except ConnectionError as exc:
            raise ValueError(f"--ray-address {address}: {exc}") from None
        started = True
    try:
        remote = ray.remote(_run_chunk)
        chunks = [todo[i::workers] for i in range(workers) if todo[i::workers]]
        # small tasks keep the progress bar moving: split each worker's share into pieces of 4
        pieces = [c[j : j + 4] for c in chunks for j in range(0, len(c), 4)]
        pending = [remote.remote(spec, piece) for piece in pieces]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield from ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()


def _run_chunk(spec, items: list[tuple[int, int]]) -> list[tuple[int, dict]]:
    from baselines.lab.episodes import one_blas_thread, run_episode

    one_blas_thread()
    env, policy = spec.make_env(), spec.make_policy()
    out = []
    for index, seed in items:
        row = run_episode(env, policy, seed)
        row["episode"] = index
        out.append((index, row))
    return out
