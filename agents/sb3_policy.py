"""A saved Stable-Baselines3 model (PPO or SAC) as a :class:`baselines.policy.Policy`.

.. warning::
    SB3 model files are zip archives whose parameters and attributes are restored with
    ``pickle``/``cloudpickle``: loading a file can execute arbitrary code. Load only files you
    trust (for example the ones under ``models/`` or those you trained yourself).

So a model file is loaded only if it is trusted (:func:`check_model_trust`), else
:class:`UntrustedModelError` says how to opt in:

* the shipped models: their SHA-256 is in ``models/SHA256SUMS`` (any copy of them, anywhere);
* files trusted by hash in this process and its workers: :func:`trust_model_file` (``vo-env
  train`` does it for the models it writes);
* any file, once ``VO_ENV_TRUST_MODELS=1`` is set (:func:`trust_all_models`; the commands'
  ``--trust-model`` flag).

Both opt-ins live in environment variables, so worker processes started afterwards inherit them.

Models trained by ``scripts/train.py`` carry their adapter settings in the model attribute
``vo_adapter`` (saved inside the zip): the observation scale vector (see
:mod:`agents.wrappers`) and the action scale (m/s^2 per unit of normalised action). Other
models are used as they are: with no observation scaling, and with ``[-1, 1]`` actions
multiplied by the env's ``accel_limit`` (any other action box is taken as physical units).
"""

from __future__ import annotations

import functools
import hashlib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from agents.features import ObservationEncoder
from agents.residual import GoalResidual
from baselines.policy import Policy

ADAPTER_ATTR = "vo_adapter"

#: ``1``: trust (load) any model file (``--trust-model``).
TRUST_ENV = "VO_ENV_TRUST_MODELS"
#: Comma-separated SHA-256 digests of model files trusted by :func:`trust_model_file`.
TRUSTED_HASHES_ENV = "VO_ENV_TRUSTED_MODEL_SHA256"
#: ``sha256sum`` lines of the shipped models (``models/`` of the repository).
SHIPPED_MANIFEST = Path(__file__).resolve().parents[1] / "models" / "SHA256SUMS"
#: The warning shown wherever a model path is accepted.
PICKLE_WARNING = ("SB3 model files are pickles: loading one runs any code it holds. Load only files you "
                  "trust; files other than the shipped models need --trust-model.")  # fmt: skip
#: ``--help`` text of the commands' ``--trust-model`` flag.
TRUST_FLAG_HELP = ("load SB3 model files that are not shipped models (a pickle runs any code it holds: only "
                   "files you trust)")  # fmt: skip
#: Observation size without neighbours and per neighbour slot (vo_env.env: 11 + 6 K).
_SELF_FEATURES, _NEIGHBOR_FEATURES = 11, 6


class UntrustedModelError(ValueError):
    """A model file that is neither a shipped model nor trusted by an explicit opt-in."""


@functools.lru_cache(maxsize=4)
def shipped_model_hashes(manifest: Path = SHIPPED_MANIFEST) -> dict[str, str]:
    """SHA-256 digest -> file name of the shipped models (empty without the manifest)."""
    try:
        lines = manifest.read_text(encoding="utf-8").splitlines()
    except OSError:
        return {}
    pairs = (line.split(maxsplit=1) for line in lines if line.strip() and not line.startswith("#"))
    return {digest.lower(): name.strip().lstrip("*") for digest, name in pairs}


def file_sha256(path: str | Path) -> str:
    """The SHA-256 digest (hex) of a file's current bytes (never cached: a check that a cache
    keyed on size and modification time would answer can be fooled by a same-size rewrite)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def trust_model_file(path: str | Path) -> str:
    """Trust the model file at ``path`` as it is now (by its SHA-256, here and in workers started later)."""
    digest = file_sha256(path)
    known = [d for d in os.environ.get(TRUSTED_HASHES_ENV, "").split(",") if d]
    if digest not in known:
        os.environ[TRUSTED_HASHES_ENV] = ",".join([*known, digest])
    return digest


def trust_all_models() -> None:
    """Trust every model file from now on (``--trust-model``; inherited by worker processes)."""
    os.environ[TRUST_ENV] = "1"


def check_model_trust(path: str | Path, data: bytes | None = None) -> None:
    """Return if the model file (or ``data``, the bytes read from it) may be loaded (see the
    module docstring), else raise :class:`UntrustedModelError` saying why and how to opt in."""
    if os.environ.get(TRUST_ENV) == "1":
        return
    digest = hashlib.sha256(data).hexdigest() if data is not None else file_sha256(path)
    if digest in shipped_model_hashes() or digest in os.environ.get(TRUSTED_HASHES_ENV, "").split(","):
        return
    raise UntrustedModelError(
        f"{path}: not a shipped model (SHA-256 {digest[:16]}... is not in models/SHA256SUMS). "
        f"{PICKLE_WARNING} To load it: --trust-model on the command line, or "
        f"agents.sb3_policy.trust_model_file(path) or {TRUST_ENV}=1 in Python"
    )


def load_model(path: str | Path, device: str = "cpu", trust: bool = False) -> Any:
    """Load a PPO or SAC model for prediction, picking the class from the stored policy class.

    The file must be trusted (:func:`check_model_trust`) unless ``trust`` is True: loading an
    SB3 file unpickles it, which can run arbitrary code.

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
    raw = path.read_bytes()  # read once: what is checked is what is loaded
    if not trust:
        check_model_trust(path, raw)
    data, _, _ = load_from_zip_file(io.BytesIO(raw), device=device, load_data=True)
    policy_class = (data or {}).get("policy_class")
    is_sac = isinstance(policy_class, type) and issubclass(policy_class, SACPolicy)
    with torch.random.fork_rng(devices=[]):
        if is_sac:  # no replay buffer is needed for prediction
            return SAC.load(io.BytesIO(raw), device=device, seed=None, buffer_size=1)
        return PPO.load(io.BytesIO(raw), device=device, seed=None)


class SB3Policy(Policy):
    """Deterministic actions of a saved SB3 model for all live agents, in one batched call.

    Args:
        path: the ``.zip`` written by ``model.save`` (trusted files only: pickle; see
            :func:`check_model_trust`).
        device: torch device, ``"cpu"`` by default.
        trust: load ``path`` even if it is not trusted (you vouch for the file).

    Raises ValueError at load for a model that cannot act in vo-env: an action space other than
    a 2-D box, or observations whose size is not ``11 + 6 K`` for a neighbour count K.
    """

    name = "ppo"

    def __init__(self, path: str | Path, device: str = "cpu", trust: bool = False) -> None:
        super().__init__()
        self.path = str(path)
        self.model = load_model(path, device=device, trust=trust)
        space = self.model.action_space
        if getattr(space, "shape", None) != (2,) or not hasattr(space, "low"):
            raise ValueError(f"model {self.path!r}: its action space {space} is not a 2-D box (planar "
                             "accelerations); vo-env agents take actions of shape (2,)")  # fmt: skip
        obs_shape = getattr(self.model.observation_space, "shape", None)
        self.obs_dim = int(np.prod(obs_shape)) if obs_shape else -1
        k, extra = divmod(self.obs_dim - _SELF_FEATURES, _NEIGHBOR_FEATURES)
        if obs_shape is None or len(obs_shape) != 1 or k < 0 or extra:
            sizes = f"{_SELF_FEATURES} + {_NEIGHBOR_FEATURES} K for K neighbour slots"
            raise ValueError(f"model {self.path!r}: observations of shape {obs_shape} are not vo-env's "
                             f"(size {sizes})")  # fmt: skip
        #: the env's ``n_neighbors`` this model was trained with (its observation size says)
        self.n_neighbors = k
        adapter: dict = getattr(self.model, ADAPTER_ATTR, None) or {}
        #: how observations are encoded for the network (None: as the env gives them)
        self.encoder = ObservationEncoder.from_settings(adapter, self.obs_dim)
        self.action_scale: float | None = adapter.get("action_scale")
        #: the base controller the model's actions are added to (None: actions are the inputs)
        self.residual = GoalResidual.from_settings(adapter)
        space = self.model.action_space
        self._unit_box = bool(np.allclose(space.low, -1.0) and np.allclose(space.high, 1.0))
        self._scale = float(self.action_scale) if self.action_scale is not None else 1.0

    def reset(self, env, seed: int | None = None) -> None:
        super().reset(env, seed)
        dim = env.observation_space(env.possible_agents[0]).shape[0]
        if dim != self.obs_dim:
            raise ValueError(
                f"model {self.path!r} expects observations of size {self.obs_dim} (n_neighbors="
                f"{self.n_neighbors}), the env gives {dim}: make the env with n_neighbors={self.n_neighbors}"
            )
        if self.action_scale is not None:
            self._scale = float(self.action_scale)
        else:
            self._scale = float(env.accel_limit) if self._unit_box else 1.0

    def act(self, observations: dict[str, np.ndarray], infos: dict[str, dict]) -> dict[str, np.ndarray]:
        agents = list(observations)
        if not agents:
            return {}
        raw = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        batch = raw if self.encoder is None else self.encoder(raw)
        actions, _ = self.model.predict(batch, deterministic=True)
        u = np.asarray(actions, dtype=np.float64).reshape(len(agents), 2) * self._scale
        if self.residual is not None:
            u = u + self.residual.base(raw)
        u = self.clip(u)
        return dict(zip(agents, u, strict=True))
