"""Train one shared SB3 PPO policy for every agent with the project's adapters, save and evaluate it.

Shows the pieces ``scripts/train.py`` is made of, in a readable minimum:

* each training env is ``vo_env.parallel_env`` -> ``ScaleActions`` (the network acts in
  ``[-1, 1]^2``, times ``accel_limit`` m/s^2) -> ``ScaleObservations`` (lengths / 4 m, ...);
* ``agents.vec_env.MultiAgentVecEnv`` makes every agent of every env one SB3 vector slot, so one
  network acts for all of them (parameter sharing) and agents that finish early are handled;
* the model carries its scales in ``vo_adapter``, so ``baselines.lab.registry.make_policy("ppo:PATH")``
  feeds it physical observations and gets physical actions back, and
  ``baselines.lab.evaluation.evaluate`` / ``run_episode`` score it like any planner.

Run::

    python examples/train_sb3.py                 # 200k agent-steps on circle4, 20 evaluation episodes
    python examples/train_sb3.py --tiny          # 256 agent-steps, 2 short episodes (a few seconds)

The tiny run learns nothing; it only exercises the code path. The full run took under two
minutes on one core of this project's machine (about 3,000 agent-steps/s) and its model, seed 0,
scored success rate 1.00 and goal rate 1.00 on the 20 evaluation episodes (one run; the shipped
``models/`` were trained for 2M agent-steps with ``scripts/train.py``). Output: ``--out`` (a
``.zip``, trusted files only: SB3 models are pickles).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from stable_baselines3.common.logger import Logger

import vo_env
from agents.padding_free import PaddingFreePPO
from agents.sb3_policy import ADAPTER_ATTR, trust_model_file
from agents.vec_env import MultiAgentVecEnv
from agents.wrappers import ScaleActions, ScaleObservations
from baselines.lab.evaluation import EvalSpec, evaluate, run_episode, summarize
from baselines.lab.registry import make_policy


def make_training_env(options: dict) -> ScaleObservations:
    """The env as the network sees it: normalised actions and observations."""
    return ScaleObservations(ScaleActions(vo_env.parallel_env(**options)))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--tiny", action="store_true", help="a few hundred agent-steps (for tests)")
    parser.add_argument("--out", default="ppo_circle4.zip", help="where the model is saved")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    # budget: agent-steps, parallel envs, PPO steps per slot per rollout, minibatch, evaluation episodes
    budget = (256, 1, 32, 64, 2) if args.tiny else (200_000, 4, 256, 1024, 20)
    timesteps, n_envs, n_steps, batch, episodes = budget
    scene = {"scenario": "circle", "n_agents": 4, "noise_scale": 1.0}
    if args.tiny:
        scene["max_steps"] = 40  # 2 s episodes
    torch.set_num_threads(1)  # a small MLP runs fastest on one thread

    # training: collisions end the colliding agents' episodes (a clear signal to learn from)
    venv = MultiAgentVecEnv([lambda: make_training_env({**scene, "on_collision": "terminate"})] * n_envs)
    # SB3's PPO whose minibatches skip the slots of agents that ended while their env goes on
    epochs = 4 if args.tiny else 10
    model = PaddingFreePPO("MlpPolicy", venv, n_steps=n_steps, batch_size=batch, n_epochs=epochs,
                           seed=args.seed, device="cpu", policy_kwargs={"log_std_init": -1.0})  # fmt: skip
    model.set_logger(Logger(folder=None, output_formats=[]))  # quiet, and no SB3-<date> folder in /tmp
    base = venv.envs[0]
    # what SB3Policy ("ppo:PATH") needs to turn physical observations into the network's and back
    adapter = {**base.encoder.settings(), "action_scale": base.unwrapped.accel_limit}
    setattr(model, ADAPTER_ATTR, adapter)
    model.learn(timesteps)  # agent-steps: n_envs * n_agents per env step
    model.save(args.out)
    trust_model_file(args.out)  # our own file: "ppo:PATH" loads only shipped or trusted pickles
    print(f"trained {model.num_timesteps} agent-steps, saved {Path(args.out).resolve()}")

    # evaluation with the shared harness (collisions do not end episodes; episode e has seed 1000 + e)
    rows = evaluate(EvalSpec(f"ppo:{args.out}", scene), episodes, seed=1000, progress=False)
    summary = summarize(rows)
    print(f"evaluated {summary['episodes']} episodes: success rate {summary['success_rate']:.2f}, "
          f"goal rate {summary['goal_rate']:.2f}, collisions {summary['collisions_total']}, "
          f"min distance {summary['min_distance']:.3f} m")  # fmt: skip
    # any episode can be replayed alone: same seed, same deterministic policy, same metrics
    row = run_episode(vo_env.parallel_env(**scene), make_policy(f"ppo:{args.out}"), seed=1000)
    same = row["min_distance"] == rows[0]["min_distance"] and row["steps"] == rows[0]["steps"]
    print(f"episode 0 replayed alone: min distance {row['min_distance']:.3f} m, identical: {same}")
    return summary


if __name__ == "__main__":
    main()
