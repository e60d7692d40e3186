"""The ``vo-env`` command: one sub-command per job, each with the flags of its script.

    vo-env run --policy vo-mpc --scenario paper4 --out results/main
    vo-env evaluate --policy goal+shield --scenario circle --episodes 20 --json out.json
    vo-env train --scenario circle --n-agents 6 --total-timesteps 200000 --out runs/ppo
    vo-env scenarios
    vo-env SUB-COMMAND --help

A sub-command's module is imported only when it runs, so ``vo-env --help`` and light
sub-commands work without the extras that heavy ones need (``train`` needs ``vo-env[rl]``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

__all__ = ["COMMANDS", "main"]

#: sub-command -> (module under baselines.lab.commands, one-line help, extra it needs or "")
COMMANDS: dict[str, tuple[str, str, str]] = {
    "run": ("run", "one episode of a policy on a scene, with plots and a GIF", "lab"),
    "evaluate": ("evaluate", "Monte Carlo evaluation of a policy; a JSON summary", "lab"),
    "train": ("train", "train a PPO or SAC policy with Stable-Baselines3", "rl"),
    "compare": ("compare", "learned policies against the planners, with and without the shield", "all"),
    "reproduce": ("reproduce", "the paper's figures, Table II and more scenes (resumable)", "lab"),
    "benchmark": ("benchmark", "speed of the env, the planner and the shield, side by side", "lab"),
    "stress": ("stress", "procedurally drawn scenes x policies x noise levels (resumable)", "lab"),
    "shortfall": ("shortfall", "why agents miss their goals on stress scenes: slow or stuck", "lab"),
    "scenarios": ("scenarios", "list the built-in scenes and the shipped scenario files", ""),
    "migrate": ("migrate", "upgrade saved experiment cells to the current cell schema", "lab"),
}


#: the modules of each extra (pyproject.toml) that a sub-command needs
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "": (),
    "lab": ("tqdm", "threadpoolctl", "matplotlib"),
    "rl": ("stable_baselines3", "torch"),
    "all": ("tqdm", "threadpoolctl", "matplotlib", "stable_baselines3", "torch", "pyrvo"),
}


def missing_modules(extra: str) -> list[str]:
    """The modules of ``extra`` that are not importable here."""
    return [m for m in EXTRA_MODULES[extra] if importlib.util.find_spec(m) is None]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vo-env",
        description="Safe multi-agent motion planning: environment, VO-MPC planner and shield.",
        epilog="Each sub-command takes --help. The scripts in scripts/ take the same flags.",
    )
    sub = p.add_subparsers(dest="command", metavar="SUB-COMMAND", required=True)
    for name, (_module, help_text, _extra) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    from vo_env import __version__

    p.add_argument("--version", action="version", version=f"vo-env {__version__}")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run ``vo-env SUB-COMMAND ARGS...``; the sub-command's exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = _parser()
    if not argv or argv[0].startswith("-"):
        parser.parse_args(argv)  # --help, --version, or the usage error of a missing sub-command
        return 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        parser.parse_args([name])  # argparse's "invalid choice" error, exit 2
    module_name, _help, extra = COMMANDS[name]
    hint = f'pip install "vo-env[{extra}]"' if extra else "reinstall vo-env"
    missing = missing_modules(extra)
    if missing:
        needs = ", ".join(missing)
        print(f"vo-env {name}: error: needs {needs}, not installed here: {hint}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(f"baselines.lab.commands.{module_name}")
    except ImportError as exc:
        print(f"vo-env {name}: error: {exc} (install what it needs: {hint})", file=sys.stderr)
        return 2
    # the sub-command's parser names itself "vo-env NAME" in usage and error lines, and the
    # command lines that runs record are the user's
    sys.argv = [f"vo-env {name}", *rest]
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
