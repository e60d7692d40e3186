"""Why not every agent got home: slow progress or a deadlock, per stress scene.

For each seed, one episode of the policy on the stress family; where some agent is not home at
the step limit, the same episode again with a step limit ``--factor`` times longer. Agents that
arrive then were only slow (the scene's limit, 1.5 T + 4 s, was too short for them); agents
still not home are stuck. One JSON line per seed, appended to ``--out`` (a rerun skips the seeds
already there, so an interrupted run resumes):

    vo-env shortfall --policy vo-mpc --seeds 0 200 --out runs/shortfall.jsonl
    vo-env shortfall --policy vo-mpc --option route=false --seeds 0 200 --out runs/no-route.jsonl

Fields: ``seed``, ``scenario``, ``n`` agents, ``home`` at the limit, ``collided``, ``limit``
(steps), ``T`` (s, the reference duration); where some agent is not home also
``not_home_distance`` (m, each one's distance to its goal), ``home_longer`` and
``collided_longer`` (with the longer limit).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

import vo_env
from baselines.lab.episodes import run_episode
from baselines.lab.registry import make_policy
from vo_env import validation as check


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy", default="vo-mpc")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a policy option (repeatable), value parsed as JSON if it parses")  # fmt: skip
    parser.add_argument(
        "--seeds", type=check.cli_int(0), nargs=2, default=(0, 200), metavar=("FIRST", "STOP")
    )
    parser.add_argument("--noise", type=check.cli_float(0.0, check.MAX_NOISE_SCALE), default=1.0)
    parser.add_argument(
        "--factor", type=check.cli_int(2, 100), default=3, help="the longer step limit, x the scene's"
    )
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    options = {}
    for item in args.option:
        key, sep, value = item.partition("=")
        if not sep or not key:
            parser.error(f"--option expects KEY=VALUE, got {item!r}")
        options[key] = check.option_value(value)
    try:
        policy = make_policy(args.policy, **options)
    except ValueError as exc:
        parser.error(str(exc))
    done = set()
    if args.out.exists():
        done = {json.loads(line)["seed"] for line in args.out.read_text().splitlines() if line.strip()}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    seeds = [s for s in range(*args.seeds) if s not in done]
    with args.out.open("a") as out:
        for seed in tqdm(seeds, desc="scenes"):
            env = vo_env.parallel_env("stress", noise_scale=args.noise)
            row = run_episode(env, policy, seed)
            n, limit = row["n_agents"], env.scenario.max_steps
            record = {"seed": seed, "scenario": row["scenario"], "n": n, "home": row["agents_at_goal"],
                      "collided": row["collisions"] > 0, "limit": limit,
                      "T": row["reference_duration"]}  # fmt: skip
            if row["agents_at_goal"] < n:
                away = np.hypot(*(env.world.x[:n, :2] - env.scenario.goals).T)  # true positions at the end
                late = [i for i, t in enumerate(row["time_to_goal"]) if t is None]
                record["not_home_distance"] = [round(float(away[i]), 2) for i in late]
                longer = vo_env.parallel_env("stress", noise_scale=args.noise, max_steps=args.factor * limit)
                again = run_episode(longer, policy, seed)
                record["home_longer"], record["collided_longer"] = (
                    again["agents_at_goal"],
                    again["collisions"] > 0,
                )
            out.write(json.dumps(record) + "\n")
            out.flush()
    rows = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    short = [r for r in rows if r["home"] < r["n"]]
    stuck = [r for r in short if r["home_longer"] < r["n"]]
    print(f"{len(rows)} scenes: every agent home in {len(rows) - len(short)}; of the {len(short)} others, "
          f"{len(short) - len(stuck)} get every agent home with a {args.factor}x limit, "
          f"{len(stuck)} do not")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
