"""``vo-env train``, as a script: the same flags (``python scripts/train.py --help``)."""

from baselines.lab.commands.train import main

if __name__ == "__main__":
    raise SystemExit(main())
