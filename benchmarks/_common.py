"""What every benchmark prints beside its tables: the date, the machine and the package versions."""

from __future__ import annotations

import datetime
import os
import platform
from importlib import metadata


def machine_lines(packages) -> list[str]:
    """``# date:``, ``# machine:`` and ``# versions:`` lines (the qpbenchmark convention)."""
    vers = []
    for name in packages:
        try:
            vers.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            vers.append(f"{name} (not installed)")
    return [f"# date: {datetime.datetime.now().isoformat(timespec='seconds')}",
            f"# machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores; python {platform.python_version()}",
            f"# versions: {', '.join(vers)}"]
