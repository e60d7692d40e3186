"""``vo-env benchmark``, as a script: the same flags (``python scripts/benchmark.py --help``)."""

from baselines.lab.commands.benchmark import main

if __name__ == "__main__":
    raise SystemExit(main())
