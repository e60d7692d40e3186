"""``vo-env run``, as a script: the same flags (``python scripts/run.py --help``)."""

from baselines.lab.commands.run import main

if __name__ == "__main__":
    raise SystemExit(main())
