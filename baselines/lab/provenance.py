"""Where and when a result was measured: the machine facts every result file records."""

from __future__ import annotations

import platform
from pathlib import Path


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
    from importlib import metadata

    try:
        wheel = metadata.distribution("daqp").read_text("WHEEL") or ""
    except metadata.PackageNotFoundError:
        return "not installed"
    tags = [line.split(":", 1)[1].strip() for line in wheel.splitlines() if line.startswith("Tag:")]
    return ", ".join(tags) or "unknown"
