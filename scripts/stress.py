"""``vo-env stress``, as a script: the same flags (``python scripts/stress.py --help``)."""

from baselines.lab.commands.stress import main

if __name__ == "__main__":
    raise SystemExit(main())
