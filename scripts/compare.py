"""``vo-env compare``, as a script: the same flags (``python scripts/compare.py --help``)."""

from baselines.lab.commands.compare import main

if __name__ == "__main__":
    raise SystemExit(main())
