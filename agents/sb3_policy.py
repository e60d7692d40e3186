"""A saved Stable-Baselines3 model (PPO or SAC) as a :class:`baselines.policy.Policy`.

.. warning::
    SB3 model files are zip archives whose parameters and attributes are restored with
    ``pickle``/``cloudpickle``: loading a file can execute arbitrary code. Load only files you
    trust (for example the ones under ``models/`` or those you trained yourself).

Models trained by ``scripts/train.py`` carry their adapter settings in the model attribute
``vo_adapter`` (saved inside the zip): the observation scale vector (see
:mod:`agents.wrappers`) and the action scale (m/s^2 per unit of normalised action). Other
models are used as they are: with no observation scaling, and with ``[-1, 1]`` actions
multiplied by the env's ``accel_limit`` (any other action box is taken as physical units).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from baselines.policy import Policy

ADAPTER_ATTR = "vo_adapter"


def load_model(path: str | Path, device: str = "cpu") -> Any:
    """Load a PPO or SAC model for prediction, picking the class from the stored policy class.

    The global torch/NumPy random state is left untouched (SB3's ``load`` would otherwise reseed
    it with the training seed and draw initial weights from it), so loading a model in the
    middle of a training run or an experiment does not change that run's random stream.
    """
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.save_util import load_from_zip_file
    from stable_baselines3.sac.policies import SACPolicy

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no SB3 model file at {str(path)!r}")
    data, _, _ = load_from_zip_file(path, device=device, load_data=True)
    policy_class = (data or {}).get("policy_class")
    is_sac = isinstance(policy_class, type) and issubclass(policy_class, SACPolicy)
    with torch.random.fork_rng(devices=[]):
        if is_sac:  # no replay buffer is needed for prediction
            return SAC.load(path, device=device, seed=None, buffer_size=1)
        return PPO.load(path, device=device, seed=None)


class SB3Policy(Policy):
    """Deterministic actions of a saved SB3 model for all live agents, in one batched call.

    Args:
        path: the ``.zip`` written by ``model.save`` (trusted files only: pickle).
        device: torch device, ``"cpu"`` by default.
    """

    name = "ppo"

    def __init__(self, path: str | Path, device: str = "cpu") -> None:
        super().__init__()
        self.path = str(path)
        self.model = load_model(path, device=device)
        self.obs_dim = int(np.prod(self.model.observation_space.shape))
        adapter: dict = getattr(self.model, ADAPTER_ATTR, None) or {}
        scale = adapter.get("obs_scale")
        self.obs_scale = None if scale is None else np.asarray(scale, dtype=np.float32)
        self.action_scale: float | None = adapter.get("action_scale")
        space = self.model.action_space
        self._unit_box = bool(np.allclose(space.low, -1.0) and np.allclose(space.high, 1.0))
        self._scale = float(self.action_scale) if self.action_scale is not None else 1.0

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        dim = env.observation_space(env.possible_agents[0]).shape[0]
        if dim != self.obs_dim:
            raise ValueError(
                f"model {self.path!r} expects observations of size {self.obs_dim}, the env gives {dim} "
                "(different n_neighbors?)"
            )
        if self.action_scale is not None:
            self._scale = float(self.action_scale)
        else:
            self._scale = float(env.accel_limit) if self._unit_box else 1.0

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        agents = list(observations)
        if not agents:
            return {}
        batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        if self.obs_scale is not None:
            batch = batch / self.obs_scale
        actions, _ = self.model.predict(batch, deterministic=True)
        u = self.clip(np.asarray(actions, dtype=np.float64).reshape(len(agents), 2) * self._scale)
        return dict(zip(agents, u, strict=True))
