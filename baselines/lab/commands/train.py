#!/usr/bin/env python
"""Train one parameter-shared PPO (or SAC) policy for every agent of a vo-env scenario.

Example (the shipped ``models/ppo_circle6.zip``; see the README for the exact command)::

    vo-env train --scenario circle --n-agents 6 --noise-scale 1 --seed 0 \\
        --total-timesteps 2000000 --out runs/ppo_circle6

How it works, in one file (CleanRL style):

* each training env is ``vo_env.parallel_env(...)`` -> optional env wrapper (``--shield``:
  the VO safety shield, which sees physical actions) -> ``ScaleActions`` (policy acts in
  ``[-1, 1]``, times ``accel_limit`` m/s^2) -> ``ScaleObservations`` (fixed physical scales,
  ``agents.wrappers``);
* ``agents.vec_env.MultiAgentVecEnv`` makes every agent of every env one SB3 vector slot
  (one shared network), handling agents that finish early; ``--total-timesteps`` therefore
  counts *agent*-steps (``n_envs * n_agents`` per env step);
* ``--batched-worlds B`` replaces both with one ``vo_env.batched_env`` of B worlds behind
  ``agents.batched_vec_env.BatchedVecEnv`` (the same world and observations, stepped in one
  NumPy call; slots that do not act are padding and are counted apart, ``real_agent_steps``;
  ``--shield`` gives every world a shield of its own, fed the same measurements);
* ``--difficulty 0 0.25 0.5 1`` (with ``--batched-worlds`` and stress scenes) is a curriculum:
  the worlds draw their scenes at each difficulty for an equal share of the budget;
* every ``--eval-every`` agent-steps the current model is saved and evaluated with
  ``baselines.lab.evaluation.evaluate`` (the same code as ``vo-env evaluate``) on seeds
  ``eval_seed ..`` which training never uses (training envs are seeded from 10^9 on);
* outputs in ``--out`` (default ``runs/<name>``): ``model.zip``, ``train.json`` (args, timing,
  evaluation history and the final evaluation), ``best_model.zip`` (best periodic evaluation),
  ``progress.csv`` (SB3 training statistics), ``checkpoints/`` and, when the ``tensorboard``
  package is importable, TensorBoard event files (with ``--shield`` also the share of agent-steps
  the shield changed and its mean correction, ``shield/intervention_rate``, ``shield/correction``).

The same ``--seed`` gives the same run (torch, the policy's sampling and the env noise are all
seeded; keep ``--torch-threads`` equal too).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib.util
import sys
import time
import types
import typing
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pettingzoo import ParallelEnv
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.logger import configure

import vo_env
from agents.batched_vec_env import BatchedVecEnv
from agents.features import FEATURES, ObservationEncoder, ObsScales
from agents.padding_free import PaddingFreePPO
from agents.residual import RESIDUAL_BASES, ResidualActions, make_residual
from agents.sb3_policy import ADAPTER_ATTR, trust_model_file
from agents.vec_env import MultiAgentVecEnv
from agents.wrappers import ScaleActions, ScaleObservations
from baselines.lab.evaluation import EvalSpec, evaluate, summarize
from baselines.lab.provenance import machine_info, package_version
from vo_env import validation as check
from vo_env.env import DEFAULT_MAX_NEIGHBORS
from vo_env.files import atomic_write_json
from vo_env.observation import observation_size

#: Training env j of a run with seed S starts from reset seed TRAIN_SEED_BASE + 1000 S + j.
TRAIN_SEED_BASE = 1_000_000_000

EnvWrapper = Callable[[ParallelEnv], ParallelEnv]


def opt(default: Any, help: str, **extra: Any) -> Any:
    """A dataclass field whose help text (and argparse extras such as ``choices``) feed ``--help``."""
    return field(default=default, metadata={"help": help, **extra})


@dataclass
class Args:
    """Every option of a training run (``--help`` lists them with these descriptions)."""

    # --- experiment
    name: str | None = opt(None, "run name; default '<algo>_<scenario><n_agents>_s<seed>'")
    out: str | None = opt(None, "output directory; default runs/<name>")
    seed: int = opt(0, "seed of torch, of the policy's action sampling and of the training envs")
    algo: str = opt("ppo", "learning algorithm", choices=("ppo", "sac"))
    total_timesteps: int = opt(2_000_000, "training budget in agent-steps (n_envs * n_agents per env step)")
    torch_threads: int = opt(1, "torch intra-op threads (1 or 2 on a 2-core machine)")
    # --- environment
    scenario: str = opt("circle", "training scenario (a vo_env scenario name)")
    n_agents: int = opt(6, "number of agents of generated scenarios; 0 = the scenario's own (paper*)")
    scenes: tuple[str, ...] = opt((), "train on several scenes instead: NAME or NAME:N_AGENTS entries (e.g. "
                                  "circle:6 crossing:8 movers:6), dealt round-robin to the --n-envs training "
                                  "envs and all evaluated; overrides --scenario and --n-agents")  # fmt: skip
    noise_scale: float = opt(1.0, "process/measurement noise scale s (s * W)")
    n_envs: int = opt(4, "parallel training envs; SB3 sees n_envs * n_agents vector slots")
    difficulty: tuple[float, ...] = opt(
        (),
        "with --batched-worlds and stress scenes: a curriculum, difficulty stages in [0, 1], each for an "
        "equal share of --total-timesteps (e.g. 0 0.25 0.5 1); evaluation uses the family's default (1)",
    )
    batched_worlds: int = opt(0, "train on one batched env (vo_env.batched) of this many worlds instead of "
                              "--n-envs ParallelEnvs; world j plays scene j %% len(scenes) "
                              "(0: ParallelEnvs)")  # fmt: skip
    on_collision: str = opt("terminate", "training env's collision handling (evaluation always uses "
                            "'continue')", choices=("continue", "terminate", "end"))  # fmt: skip
    max_steps: int | None = opt(None, "override the scenario's episode step limit (training envs only)")
    hold_goal: bool = opt(False, "training envs only: an agent at its goal stays live until the step limit "
                          "(terminate_on_goal=False), so the policy also learns to stop and stay there; "
                          "evaluation keeps the default (an agent ends at its goal)")  # fmt: skip
    at_goal_reward: float = opt(0.0, "training envs only: reward per step an agent is at its goal "
                                "(RewardSpec.at_goal; with --hold-goal it pays to stay there)")  # fmt: skip
    features: str = opt(
        "scaled",
        "observation encoding: 'scaled' (every entry by a fixed scale) or 'ego' "
        "(goal direction, neighbour proximity and time to collision; no absolute "
        "position; agents/features.py)",
        choices=FEATURES,
    )
    obs_length_scale: float = opt(ObsScales.length, "observation scale of lengths, m")
    obs_velocity_scale: float = opt(ObsScales.velocity, "observation scale of velocities, m/s")
    obs_radius_scale: float = opt(ObsScales.radius, "observation scale of radii, m")
    residual: str = opt("none", "'goal': the policy's action is added to the goal tracker's (residual "
                        "learning, agents/residual.py; the model applies it at inference too); 'none': "
                        "the action is the acceleration", choices=RESIDUAL_BASES)  # fmt: skip
    shield: bool = opt(False, "train with the VO safety shield in the loop (ParallelEnvs: "
                       "baselines.shield.ShieldWrapper; batched worlds: one shield per world)")  # fmt: skip
    intervention_penalty: float = opt(0.0, "with --shield: reward minus this times the shield's correction "
                                      "(m/s^2) whenever it intervenes (ShieldWrapper)")  # fmt: skip
    # --- optimisation (shared)
    learning_rate: float = opt(3e-4, "Adam learning rate")
    gamma: float = opt(0.99, "discount factor per 0.05 s step")
    batch_size: int = opt(2048, "minibatch size (PPO) / sampled batch size (SAC)")
    net_arch: tuple[int, ...] = opt((128, 128), "hidden layer sizes of the actor and of the critic")
    # --- PPO
    n_steps: int = opt(256, "PPO: env steps per slot per rollout (rollout = n_steps * slots)")
    n_epochs: int = opt(10, "PPO: optimisation epochs per rollout")
    gae_lambda: float = opt(0.95, "PPO: GAE lambda")
    clip_range: float = opt(0.2, "PPO: policy clip range")
    ent_coef: float = opt(0.0, "PPO: entropy bonus coefficient")
    vf_coef: float = opt(0.5, "PPO: value loss coefficient")
    max_grad_norm: float = opt(0.5, "PPO: gradient norm clip")
    target_kl: float | None = opt(None, "PPO: stop an update's epochs early beyond this KL")
    log_std_init: float = opt(-1.0, "PPO: initial log std of the Gaussian policy (normalised actions)")
    padding_free: bool = opt(True, "PPO: minibatches of real transitions only (agents/padding_free.py); "
                             "--no-padding-free trains on every slot-step, padding included, as SB3's PPO "
                             "does (the shipped models made before 2026-12-18 were trained so)")  # fmt: skip
    # --- SAC
    buffer_size: int = opt(1_000_000, "SAC: replay buffer size (transitions)")
    learning_starts: int = opt(10_000, "SAC: agent-steps of random actions before learning")
    tau: float = opt(0.005, "SAC: target network soft-update rate")
    gradient_steps: int = opt(4, "SAC: gradient steps per vector-env step")
    # --- evaluation, checkpoints, logging
    eval_every: int = opt(250_000, "agent-steps between evaluations (0: only the final one)")
    eval_episodes: int = opt(20, "episodes per evaluation")
    eval_seed: int = opt(1_000_000, "base seed of evaluation episodes (episode e uses eval_seed + e)")
    checkpoint_every: int = opt(1_000_000, "agent-steps between checkpoints in out/checkpoints (0: none)")
    progress: bool = opt(True, "show a progress bar")
    tensorboard: bool = opt(True, "write TensorBoard logs if the tensorboard package is importable")
    verbose: int = opt(0, "SB3 verbosity (1 prints the training statistics table)")

    def __post_init__(self) -> None:
        self.net_arch = tuple(int(n) for n in self.net_arch)
        for key in ("total_timesteps", "n_envs", "torch_threads", "n_steps", "n_epochs", "batch_size"):
            if getattr(self, key) < 1:
                raise ValueError(f"--{key.replace('_', '-')} must be >= 1")
        self._check_numbers()
        if not (np.isfinite(self.intervention_penalty) and self.intervention_penalty >= 0):
            raise ValueError("--intervention-penalty must be a number >= 0")
        if self.intervention_penalty and not self.shield:
            raise ValueError("--intervention-penalty needs --shield")
        if self.n_agents < 0 or self.eval_episodes < 0 or self.eval_every < 0 or self.checkpoint_every < 0:
            raise ValueError("--n-agents, --eval-episodes, --eval-every and --checkpoint-every must be >= 0")
        self.scenes = tuple(str(entry) for entry in self.scenes)
        for entry in self.scenes:
            parse_scene(entry)  # ValueError naming the entry
        if self.batched_worlds < 0:
            raise ValueError("--batched-worlds must be >= 0")
        if self.batched_worlds and self.batched_worlds < len(self.scenes):
            raise ValueError(f"--batched-worlds ({self.batched_worlds}) must be >= the number of --scenes "
                             f"({len(self.scenes)})")  # fmt: skip
        self.difficulty = tuple(float(d) for d in self.difficulty)
        for d in self.difficulty:
            check.number("--difficulty", d, minimum=0.0, maximum=1.0)
        if self.difficulty and not self.batched_worlds:
            raise ValueError("--difficulty (a curriculum) needs --batched-worlds")
        if self.difficulty and any(name != "stress" for name, _ in scene_list(self)):
            raise ValueError("--difficulty needs stress scenes (--scenario stress or --scenes stress:N ...)")
        if self.scenes and self.n_envs < len(self.scenes) and not self.batched_worlds:
            raise ValueError(f"--n-envs ({self.n_envs}) must be >= the number of --scenes "
                             f"({len(self.scenes)})")  # fmt: skip
        if self.name is None:
            if self.scenes:
                label = "+".join(entry.replace(":", "") for entry in self.scenes)
            else:
                label = f"{self.scenario}{self.n_agents if self.n_agents else ''}"
            self.name = f"{self.algo}_{label}_s{self.seed}"
        if self.out is None:
            self.out = str(Path("runs") / self.name)

    def _check_numbers(self) -> None:
        """Finite numbers in range for the float options, seeds >= 0 (:mod:`vo_env.validation`)."""

        def flag(key: str) -> str:
            return "--" + key.replace("_", "-")

        for key in ("seed", "eval_seed"):
            check.integer(flag(key), getattr(self, key), minimum=0)
        check.number("--noise-scale", self.noise_scale, minimum=0.0, maximum=check.MAX_NOISE_SCALE)
        for key in ("learning_rate", "obs_length_scale", "obs_velocity_scale", "obs_radius_scale",
                    "clip_range", "max_grad_norm"):  # fmt: skip
            check.positive(flag(key), getattr(self, key))
        for key in ("gamma", "gae_lambda", "tau"):
            check.number(flag(key), getattr(self, key), minimum=0.0, maximum=1.0)
        for key in ("at_goal_reward", "ent_coef", "vf_coef", "log_std_init", "intervention_penalty"):
            check.number(flag(key), getattr(self, key), maximum=check.MAX_WEIGHT)
        if self.target_kl is not None:
            check.positive("--target-kl", self.target_kl)
        if self.max_steps is not None:
            check.integer("--max-steps", self.max_steps, minimum=1, maximum=check.MAX_STEPS)
        if any(n < 1 for n in self.net_arch):
            raise ValueError(f"--net-arch sizes must be >= 1, got {list(self.net_arch)}")


def parse_args(argv: list[str] | None = None) -> Args:
    """Build an argparse parser from the fields of :class:`Args` and parse ``argv``."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    hints = typing.get_type_hints(Args)
    for f in dataclasses.fields(Args):
        flag = "--" + f.name.replace("_", "-")
        kind = hints[f.name]
        kw: dict[str, Any] = {"default": f.default, "help": f"{f.metadata['help']} (default: %(default)s)"}
        if "choices" in f.metadata:
            kw["choices"] = f.metadata["choices"]
        args = typing.get_args(kind)
        if kind is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(kind) is tuple:
            kw.update(nargs="+", type=args[0])
        elif isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
            kw["type"] = next(a for a in args if a is not type(None))
        else:
            kw["type"] = kind
        parser.add_argument(flag, **kw)
    ns = parser.parse_args(argv)
    try:
        args = Args(**vars(ns))
        check.output_dir("--out", args.out)  # before training, not after it
        return args
    except ValueError as exc:
        parser.error(str(exc))
        raise  # unreachable


# ------------------------------------------------------------------------------ environments
def parse_scene(entry: str) -> tuple[str, int]:
    """``"NAME"`` or ``"NAME:N_AGENTS"`` -> (name, n_agents; 0 = the scenario's own)."""
    name, sep, count = entry.partition(":")
    if not name or (sep and not count.isdigit()):
        raise ValueError(f"--scenes entry {entry!r} is not NAME or NAME:N_AGENTS")
    return name, int(count) if sep else 0


def scene_list(args: Args) -> list[tuple[str, int]]:
    """The training scenes: ``--scenes``, or the single ``--scenario`` / ``--n-agents``."""
    return [parse_scene(e) for e in args.scenes] if args.scenes else [(args.scenario, args.n_agents)]


def env_options(args: Args, training: bool, scene: tuple[str, int] | None = None) -> dict[str, Any]:
    """Options of ``vo_env.parallel_env`` for training (``training=True``) or evaluation.

    ``scene`` (name, n_agents) picks one of :func:`scene_list`; default: the first.
    """
    name, count = scene if scene is not None else scene_list(args)[0]
    options: dict[str, Any] = {"scenario": name, "noise_scale": args.noise_scale}
    if count:
        options["n_agents"] = count
    if training:
        options["on_collision"] = args.on_collision
        if args.max_steps is not None:
            options["max_steps"] = args.max_steps
        if args.hold_goal:
            options["terminate_on_goal"] = False
        if args.at_goal_reward:
            options["reward"] = {"at_goal": args.at_goal_reward}
    return options


def shield_wrapper() -> EnvWrapper:
    """The shield env wrapper (imported here: the shield and its solvers load only when asked for)."""
    from baselines.shield import ShieldWrapper

    return ShieldWrapper


def training_wrapper(args: Args) -> EnvWrapper | None:
    """The env wrapper ``--shield`` asks for (with ``--intervention-penalty``), else None."""
    if not args.shield:
        return None
    return functools.partial(shield_wrapper(), intervention_penalty=args.intervention_penalty)


def observation_encoder(args: Args, n_neighbors: int) -> ObservationEncoder:
    """The ``--features`` encoding with the ``--obs-*-scale`` scales, for ``n_neighbors`` slots."""
    scales = ObsScales(args.obs_length_scale, args.obs_velocity_scale, args.obs_radius_scale)
    return ObservationEncoder(observation_size(n_neighbors), args.features, scales)


def make_env_fn(
    args: Args, env_wrapper: EnvWrapper | None = None, scene: tuple[str, int] | None = None
) -> Callable[[], ParallelEnv]:
    """Factory of one wrapped training env; ``env_wrapper`` sits between the env and the scaling."""

    def make() -> ParallelEnv:
        env: ParallelEnv = vo_env.parallel_env(**env_options(args, training=True, scene=scene))
        if env_wrapper is not None:
            env = env_wrapper(env)
        residual = make_residual(args.residual)
        if residual is not None:
            env = ResidualActions(env, residual)
        env = ScaleActions(env)
        return ScaleObservations(env, encoder=observation_encoder(args, env.unwrapped.n_neighbors))

    return make


def make_vec_env(args: Args, env_wrapper: EnvWrapper | None = None) -> MultiAgentVecEnv | BatchedVecEnv:
    """``n_envs`` training envs (or ``batched_worlds`` worlds); env (world) ``j`` runs scene
    ``j % len(scenes)``."""
    scenes = scene_list(args)
    if args.batched_worlds:
        if env_wrapper is not None:
            raise ValueError("--batched-worlds takes no env wrapper (--shield puts one shield per world)")
        options = env_options(args, training=True)
        shield = None
        if args.shield:  # measured as a PettingZoo env measures for its shield
            from baselines.shield import VOShield

            shield = VOShield()
            options.update(measurements=True, max_neighbors=DEFAULT_MAX_NEIGHBORS)
        del options["scenario"]
        options.pop("n_agents", None)
        # the slots are sized by the hardest stage; training starts at the first
        hardest = max(args.difficulty) if args.difficulty else None
        worlds = world_options(args, hardest)
        batch = vo_env.batched_env(scenes[0][0], args.batched_worlds, world_options=worlds, **options)
        if args.difficulty:
            batch.set_world_options(world_options(args, args.difficulty[0]))
        encoder = observation_encoder(args, batch.n_neighbors)
        return BatchedVecEnv(batch, action_scale=batch.accel_limit, encoder=encoder,
                             residual=make_residual(args.residual), shield=shield,
                             intervention_penalty=args.intervention_penalty)  # fmt: skip
    fns = [make_env_fn(args, env_wrapper, scenes[j % len(scenes)]) for j in range(args.n_envs)]
    return MultiAgentVecEnv(fns)


def world_options(args: Args, difficulty: float | None = None) -> list[dict[str, Any]]:
    """Scene options of each of the ``batched_worlds`` worlds: scene ``j % len(scenes)``."""
    scenes = scene_list(args)
    out = []
    for j in range(args.batched_worlds):
        name, count = scenes[j % len(scenes)]
        options: dict[str, Any] = {"scenario": name}
        if count:
            options["n_agents"] = count
        if difficulty is not None:
            options["difficulty"] = difficulty
        out.append(options)
    return out


class Curriculum(BaseCallback):
    """Move the batched worlds through ``--difficulty`` stages, an equal share of the budget each."""

    def __init__(self, args: Args) -> None:
        super().__init__()
        self.args, self.stage = args, 0

    def _on_step(self) -> bool:
        stages = self.args.difficulty
        stage = min(self.num_timesteps * len(stages) // self.args.total_timesteps, len(stages) - 1)
        if stage != self.stage:
            self.stage = stage
            self.training_env.env.set_world_options(world_options(self.args, stages[stage]))
            print(
                f"[curriculum] {self.num_timesteps:>10,d} agent-steps: difficulty {stages[stage]:g}",
                flush=True,
            )
        self.logger.record("curriculum/difficulty", stages[self.stage])
        return True


def make_model(args: Args, venv: MultiAgentVecEnv | BatchedVecEnv) -> BaseAlgorithm:
    """The SB3 model, seeded, with the adapter settings that ``SB3Policy`` needs attached."""
    arch = list(args.net_arch)
    if args.algo == "ppo":
        ppo = PaddingFreePPO if args.padding_free else PPO
        model: BaseAlgorithm = ppo(
            "MlpPolicy", venv, learning_rate=args.learning_rate, n_steps=args.n_steps,
            batch_size=args.batch_size, n_epochs=args.n_epochs, gamma=args.gamma,
            gae_lambda=args.gae_lambda, clip_range=args.clip_range, ent_coef=args.ent_coef,
            vf_coef=args.vf_coef, max_grad_norm=args.max_grad_norm, target_kl=args.target_kl,
            policy_kwargs={"net_arch": {"pi": arch, "vf": arch}, "log_std_init": args.log_std_init},
            seed=args.seed, device="cpu", verbose=args.verbose,
        )  # fmt: skip
    else:
        model = SAC(
            "MlpPolicy", venv, learning_rate=args.learning_rate, buffer_size=args.buffer_size,
            learning_starts=args.learning_starts, batch_size=args.batch_size, tau=args.tau,
            gamma=args.gamma, train_freq=1, gradient_steps=args.gradient_steps,
            policy_kwargs={"net_arch": arch}, seed=args.seed, device="cpu", verbose=args.verbose,
        )  # fmt: skip
    # the model's own seed() call seeded envs with `seed + j`; move training off evaluation seeds
    venv.seed(TRAIN_SEED_BASE + 1000 * args.seed)
    if isinstance(venv, BatchedVecEnv):
        encoder, action_scale = venv.encoder, venv.action_scale
    else:
        encoder, action_scale = venv.envs[0].encoder, venv.envs[0].unwrapped.accel_limit
    setattr(model, ADAPTER_ATTR, {
        **encoder.settings(),
        "action_scale": float(action_scale),
        "env_options": env_options(args, training=True),
        "scenes": [env_options(args, training=True, scene=sc) for sc in scene_list(args)],
        "shield": args.shield,
        **residual_settings(args),
    })  # fmt: skip
    return model


def residual_settings(args: Args) -> dict[str, Any]:
    """The adapter entries of ``--residual`` (none without a base)."""
    residual = make_residual(args.residual)
    return {} if residual is None else residual.settings()


# ------------------------------------------------------------------------------ evaluation
def evaluate_model(model: BaseAlgorithm, path: Path, args: Args) -> dict[str, Any]:
    """Save ``model`` to ``path`` and evaluate it with the shared harness on the evaluation seeds.

    With several scenes each is evaluated on the same seeds; the summary pools every episode and
    ``per_scene`` holds each scene's own.
    """
    model.save(path)
    trust_model_file(path)  # written just now by this run: safe to load back (a pickle)
    policy = f"ppo+shield:{path}" if args.shield else f"ppo:{path}"
    rows, per_scene = [], {}
    for scene in scene_list(args):
        scene_rows = evaluate(EvalSpec(policy, env_options(args, training=False, scene=scene)),
                              args.eval_episodes, seed=args.eval_seed, progress=False)  # fmt: skip
        rows += scene_rows
        per_scene[":".join(str(v) for v in scene if v)] = _without_seeds(summarize(scene_rows))
    summary = _without_seeds(summarize(rows))
    if len(per_scene) > 1:
        summary["per_scene"] = per_scene
    return summary


def _without_seeds(summary: dict[str, Any]) -> dict[str, Any]:
    summary.pop("seeds", None)
    return summary


def format_eval(steps: int, s: dict[str, Any]) -> str:
    ttg = s.get("mean_time_to_goal")
    ttg_text = "-" if ttg is None else f"{ttg:.2f} s"
    text = (f"[eval] {steps:>10,d} agent-steps  success {s['success_rate']:.2f}  goal {s['goal_rate']:.2f}  "
            f"collisions {s['collisions_total']}  time to goal {ttg_text}")  # fmt: skip
    for scene, each in s.get("per_scene", {}).items():
        text += f"\n         {scene}: success {each['success_rate']:.2f}  goal {each['goal_rate']:.2f}"
    return text


class PeriodicEval(BaseCallback):
    """Evaluate every ``every`` agent-steps; keep the history and the best model (goal, then success)."""

    def __init__(self, args: Args, out: Path, every: int) -> None:
        super().__init__()
        self.args, self.out, self.every = args, out, every
        self.history: list[dict[str, Any]] = []
        self._next = every
        self._best: tuple[float, float] | None = None

    def _on_step(self) -> bool:
        if self.every and self.num_timesteps >= self._next:
            self._next += self.every
            summary = evaluate_model(self.model, self.out / "eval_model.zip", self.args)
            summary["timesteps"] = self.num_timesteps
            self.history.append(summary)
            for key in ("success_rate", "goal_rate", "collisions_total", "mean_time_to_goal"):
                if summary.get(key) is not None:
                    self.logger.record(f"eval/{key}", summary[key])
            score = (summary["goal_rate"], summary["success_rate"])
            if self._best is None or score > self._best:
                self._best = score
                self.model.save(self.out / "best_model.zip")
            print(format_eval(self.num_timesteps, summary), flush=True)
        return True


class ShieldLog(BaseCallback):
    """Log the shield's share of agent-steps it changed (``shield/intervention_rate``) and its mean
    correction (``shield/correction``, m/s^2) per rollout, from the slots' ``info["shield"]``."""

    def __init__(self) -> None:
        super().__init__()
        self.steps = self.interventions = 0
        self.correction = 0.0

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            tele = info.get("shield")
            if tele is not None:
                self.steps += 1
                self.interventions += bool(tele["intervened"])
                self.correction += float(tele["correction"])
        return True

    def _on_rollout_end(self) -> None:
        if self.steps:
            self.logger.record("shield/intervention_rate", self.interventions / self.steps)
            self.logger.record("shield/correction", self.correction / self.steps)
        self.steps = self.interventions = 0
        self.correction = 0.0


class TqdmProgress(BaseCallback):
    """A tqdm progress bar in agent-steps (SB3's own bar needs ``rich``)."""

    def __init__(self, total: int) -> None:
        super().__init__()
        self.total = total
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, unit="step", unit_scale=True, dynamic_ncols=True, smoothing=0.05)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


# ------------------------------------------------------------------------------ main
def train(args: Args, env_wrapper: EnvWrapper | None = None) -> dict[str, Any]:
    """Run one training; return what goes into ``train.json``."""
    if env_wrapper is None and not args.batched_worlds:
        env_wrapper = training_wrapper(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.torch_threads)
    venv = make_vec_env(args, env_wrapper)
    model = make_model(args, venv)
    use_tb = args.tensorboard and importlib.util.find_spec("tensorboard") is not None
    model.set_logger(configure(str(out), ["csv", *(["tensorboard"] if use_tb else []),
                                          *(["stdout"] if args.verbose else [])]))  # fmt: skip
    slots = venv.num_envs
    evaluator = PeriodicEval(args, out, args.eval_every)
    callbacks: list[BaseCallback] = [evaluator, *([Curriculum(args)] if args.difficulty else []),
                                     *([ShieldLog()] if args.shield else [])]  # fmt: skip
    if args.checkpoint_every:
        callbacks.append(CheckpointCallback(max(args.checkpoint_every // slots, 1), str(out / "checkpoints"),
                                            name_prefix="model"))  # fmt: skip
    use_rich = importlib.util.find_spec("rich") is not None
    if args.progress and not use_rich:
        callbacks.append(TqdmProgress(args.total_timesteps))
    where = " + ".join(args.scenes) if args.scenes else args.scenario
    holder = f"{args.batched_worlds} batched worlds" if args.batched_worlds else f"{args.n_envs} envs"
    print(f"training {args.algo} on {where} ({slots} agent slots in {holder}) "
          f"for {args.total_timesteps:,d} agent-steps -> {out}",
          flush=True)  # fmt: skip
    t0 = time.perf_counter()
    model.learn(args.total_timesteps, callback=CallbackList(callbacks),
                progress_bar=args.progress and use_rich)  # fmt: skip
    train_time = time.perf_counter() - t0
    model.save(out / "model.zip")
    final = evaluate_model(model, out / "model.zip", args) if args.eval_episodes else None
    if final is not None:
        print(format_eval(model.num_timesteps, final).replace("[eval]", "[final]"), flush=True)
    venv.close()
    record = {
        "args": asdict(args),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "timesteps": int(model.num_timesteps),
        "train_time_s": train_time,
        "agent_steps_per_s": model.num_timesteps / train_time,
        "real_agent_steps": getattr(venv, "real_steps", None),  # batched: slots that acted (no padding)
        "final_eval": final,
        "final_eval_seeds": [args.eval_seed, args.eval_seed + args.eval_episodes - 1],
        "evals": evaluator.history,
        "machine": machine_info(),
        "versions": {"torch": torch.__version__, "stable_baselines3": package_version("stable-baselines3")},
    }  # fmt: skip
    atomic_write_json(out / "train.json", record)
    print(f"saved {out / 'model.zip'} and {out / 'train.json'} ({train_time:.0f} s, "
          f"{record['agent_steps_per_s']:.0f} agent-steps/s)")  # fmt: skip
    return record


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        for scene in scene_list(args):  # fail fast on a bad scenario
            vo_env.parallel_env(**env_options(args, training=True, scene=scene))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    train(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
