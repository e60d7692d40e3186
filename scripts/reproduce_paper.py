"""``vo-env reproduce``, as a script: the same flags (``python scripts/reproduce_paper.py --help``)."""

from baselines.lab.commands.reproduce import main

if __name__ == "__main__":
    raise SystemExit(main())
