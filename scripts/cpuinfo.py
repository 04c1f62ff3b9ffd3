"""The CPU a benchmark ran on, as the scripts in this folder print it beside every figure."""

import platform
from pathlib import Path


def cpu_model():
    """`model name` of /proc/cpuinfo, or what `platform` knows elsewhere."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"
