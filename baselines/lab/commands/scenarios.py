"""List the built-in scenes (with their registry ids) and the shipped example scenario files.

vo-env scenarios
"""

from __future__ import annotations

import argparse

import numpy as np
import yaml

import vo_env
from vo_env.scenario_file import example_scenario_files, load_scenario_file


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    return p.parse_args(argv)


def _row(name: str, scenario: vo_env.Scenario, where: str) -> str:
    return f"  {name:<22} {scenario.n_agents:>6} {scenario.n_obstacles:>6} {scenario.max_steps:>9}  {where}"


def main(argv: list[str] | None = None) -> int:
    parse_args(argv)
    header = f"  {'name':<22} {'agents':>6} {'movers':>6} {'max steps':>9}  "
    print("Built-in scenes (vo_env.parallel_env(NAME, ...); options such as n_agents change them):")
    print(header + "registry id")
    for name in vo_env.SCENARIOS:
        scenario = vo_env.make_scenario(name, rng=np.random.default_rng(0))
        print(_row(name, scenario, vo_env.env_id(name)))
    print("\nShipped scenario files (vo_env.parallel_env(scenario_file=NAME), --scenario-file NAME):")
    print(header + "description")
    for name, path in example_scenario_files().items():
        scenario = load_scenario_file(path)  # validates the file
        description = (yaml.safe_load(path.read_text(encoding="utf-8")) or {}).get("description", "")
        print(_row(name, scenario, description))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
