"""``vo-env evaluate``, as a script: the same flags (``python scripts/evaluate.py --help``)."""

from baselines.lab.commands.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
