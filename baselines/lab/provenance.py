"""Where and when a result was measured: the machine facts every result file records."""

from __future__ import annotations

import os
import platform
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["cpu_model", "daqp_build", "git_commit", "load_average", "machine_info", "package_version",
           "usable_cores"]  # fmt: skip

#: the packages whose versions :func:`machine_info` records
RECORDED_PACKAGES = ("numpy", "scipy", "pettingzoo", "mpe2", "daqp", "vo-env")


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else what ``platform`` reports."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def daqp_build() -> str:
    """How the installed DAQP was built: its wheel tag, e.g. ``cp311-cp311-linux_x86_64`` for a
    local source build (``make`` builds it for this CPU) or a ``manylinux`` tag for PyPI's
    generic wheel; ``"not installed"`` or ``"unknown"`` otherwise."""
    try:
        wheel = metadata.distribution("daqp").read_text("WHEEL") or ""
    except metadata.PackageNotFoundError:
        return "not installed"
    tags = [line.split(":", 1)[1].strip() for line in wheel.splitlines() if line.startswith("Tag:")]
    return ", ".join(tags) or "unknown"


def package_version(distribution: str) -> str | None:
    """The installed version of ``distribution`` (``"vo-env"``, ``"torch"``, ...), else None."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def usable_cores() -> int | None:
    """CPU cores this process may run on (its affinity mask on Linux, else all of them)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count()


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the OS has none)."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def git_commit(cwd: str | Path | None = None) -> str:
    """The checkout's short commit, ``" (with uncommitted changes)"`` appended if tracked files
    differ; ``"unknown"`` outside a git checkout."""

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["git", *args], capture_output=True, text=True, timeout=10, check=False, cwd=cwd
        )

    try:
        head = git("rev-parse", "--short", "HEAD")
        if head.returncode != 0:
            return "unknown"
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    changed = dirty.returncode == 0 and dirty.stdout.strip()
    return head.stdout.strip() + (" (with uncommitted changes)" if changed else "")


def machine_info() -> dict[str, Any]:
    """The facts a result file records about where it was made: date (UTC), CPU, cores (all and
    usable), load average, platform, Python, the versions of :data:`RECORDED_PACKAGES` (keys with
    ``_`` for ``-``), DAQP's build and the git commit."""
    info: dict[str, Any] = {
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": usable_cores(),
        "load_average": load_average(),
        "platform": platform.platform(),
        "python": platform.python_version(),
    }
    info.update({name.replace("-", "_"): package_version(name) for name in RECORDED_PACKAGES})
    info["daqp_build"] = daqp_build()
    info["git"] = git_commit()
    return info
