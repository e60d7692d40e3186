"""Upgrade saved experiment cells to the current cell schema (see :mod:`baselines.lab.migration`).

    vo-env migrate                      # every cells/ folder under results/
    vo-env migrate my_results --dry-run # say what would change, change nothing
    vo-env migrate results --models models

A cell recorded by an older vo-env is migrated only if the current code gives it the same
settings; otherwise it is left alone and marked stale, with the setting that changed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from baselines.lab.migration import migrate


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("roots", nargs="*", type=Path, default=[Path("results")], metavar="FOLDER",
                   help="folders searched for cells (default: results)")  # fmt: skip
    p.add_argument("--models", type=Path, default=Path("models"),
                   help="the models of learned-policy cells, by file name (default: models)")  # fmt: skip
    p.add_argument("--dry-run", action="store_true", help="report what would change, change nothing")
    p.add_argument("--verbose", action="store_true", help="print every key that changes")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    for root in args.roots:
        if not root.is_dir():
            raise SystemExit(f"vo-env migrate: {root}: no such folder")
    for root in args.roots:
        log = print if args.verbose else _quiet
        report = migrate(root, models=args.models, dry_run=args.dry_run, log=log)
        print(f"{root}: {'(dry run) ' if args.dry_run else ''}{report}")
    return 0


def _quiet(_text: str) -> None:
    pass


if __name__ == "__main__":
    raise SystemExit(main())
