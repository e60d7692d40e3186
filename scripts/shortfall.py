"""``vo-env shortfall``, as a script: the same flags (``python scripts/shortfall.py --help``)."""

from baselines.lab.commands.shortfall import main

if __name__ == "__main__":
    raise SystemExit(main())
